//! `valex-learner eval --remote-env`: an exported policy's deterministic episodes on an env that
//! `valex serve-env` serves. The episodes follow `valex eval` in Python: the first reset takes the
//! seed, later ones continue the env's own random stream, one episode after another.

use anyhow::{bail, Result};
use serde::Serialize;
use valex_protocol::Space;

use crate::method::exported::ExportedPolicy;
use crate::net::remote_env::RemoteEnv;
use crate::rl::episodes::EpisodeSummary;

#[derive(Debug, Serialize)]
pub struct EvalReport {
    pub env_id: String,
    pub server: String,
    pub policy: String,
    #[serde(flatten)]
    pub summary: EpisodeSummary,
}

/// Runs `episodes` episodes on a one-env session, calling `progress(done)` after each.
pub async fn run(
    policy: &mut ExportedPolicy,
    env: &mut RemoteEnv,
    episodes: usize,
    seed: u64,
    mut progress: impl FnMut(usize),
) -> Result<EvalReport> {
    if env.num_envs() != 1 {
        bail!("evaluation steps one env; the session has {}", env.num_envs());
    }
    if !matches!(env.spec.action_space, Space::Box { .. }) {
        bail!(
            "served action space {:?} is not a Box: valex policies act in continuous Box spaces",
            env.spec.action_space
        );
    }
    let (d, a) = (policy.meta.obs_dim, policy.meta.act_dim);
    if env.obs_size() != d || env.action_size() != a {
        bail!(
            "served {} has {} observation and {} action values; the policy in {} takes {d} and gives {a}",
            env.spec.env_id,
            env.obs_size(),
            env.action_size(),
            policy.dir.display()
        );
    }
    if env.spec.env_id != policy.meta.env_id {
        tracing::warn!("the policy was trained on {}, the server serves {}", policy.meta.env_id, env.spec.env_id);
    }
    let (mut returns, mut lengths, mut successes) = (Vec::new(), Vec::new(), Vec::new());
    let mut obs = env.reset(Some(seed), &[]).await?;
    for episode in 0..episodes {
        let (mut ret, mut len) = (0.0, 0u32);
        loop {
            let x: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
            let action: Vec<f64> = policy.act(&x)?.into_iter().map(f64::from).collect();
            let step = env.step(&action).await?;
            ret += step.rewards[0];
            len += 1;
            obs = step.obs;
            if step.terminated[0] || step.truncated[0] {
                successes.push(is_success(&step.infos[0]));
                break;
            }
        }
        returns.push(ret);
        lengths.push(len);
        progress(episode + 1);
        if episode + 1 < episodes {
            obs = env.reset(None, &[]).await?;
        }
    }
    Ok(EvalReport {
        env_id: env.spec.env_id.clone(),
        server: env.spec.server.clone(),
        policy: policy.dir.display().to_string(),
        summary: EpisodeSummary::new(returns, lengths, successes),
    })
}

/// `info["is_success"]` of a served step's info JSON, where present and boolean.
fn is_success(info: &str) -> Option<bool> {
    serde_json::from_str::<serde_json::Value>(info).ok()?.get("is_success")?.as_bool()
}

#[cfg(test)]
mod tests {
    use super::is_success;

    #[test]
    fn success_is_read_from_the_info_json() {
        assert_eq!(is_success(r#"{"is_success": true, "outcome": "success"}"#), Some(true));
        assert_eq!(is_success(r#"{"is_success": false}"#), Some(false));
        assert_eq!(is_success("{}"), None);
        assert_eq!(is_success("not json"), None);
    }
}
