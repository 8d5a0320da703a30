//! Checkpoints (`runs/<name>/checkpoints/<iteration>/`) and the exported policy
//! (`runs/<name>/policy/`). Both are written into a temporary folder and renamed into place, so
//! a crash never leaves half of one.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::algo::{Algo, Spaces};
use crate::config::Config;
use crate::normalize::{ObsNormalizer, RewardScaler};

/// Everything besides tensors that a resumed run needs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub iteration: u64,
    /// Version of the weights the next batch is collected under.
    pub version: u64,
    pub global_step: u64,
    pub wall_s: f64,
    pub spaces: Spaces,
    pub obs_norm: ObsNormalizer,
    pub reward_scalers: BTreeMap<String, RewardScaler>,
    /// πi's minibatch-shuffle generator, so a resumed run shuffles as an uninterrupted one.
    #[serde(default)]
    pub exploit_shuffle: Option<RngState>,
}

/// A ChaCha8 generator's exact position.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// u128 as decimal text (JSON numbers stop at 2^53 in most readers).
    pub word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        RngState { seed: rng.get_seed(), stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }

    pub fn restore(&self) -> Result<ChaCha8Rng> {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse::<u128>().context("checkpoint RNG word_pos")?);
        Ok(rng)
    }
}

fn write_atomically(final_dir: &Path, files: &[(&str, &[u8])]) -> Result<()> {
    let parent = final_dir.parent().context("checkpoint path has no parent")?;
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = final_dir.file_name().context("no folder name")?.to_string_lossy();
    let tmp = parent.join(format!(".tmp-{name}-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    for (file, bytes) in files {
        let path = tmp.join(file);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
        std::fs::File::open(&path)?.sync_all()?;
    }
    if final_dir.exists() {
        std::fs::remove_dir_all(final_dir).with_context(|| format!("replacing {}", final_dir.display()))?;
    }
    std::fs::rename(&tmp, final_dir).with_context(|| format!("renaming into {}", final_dir.display()))?;
    Ok(())
}

pub fn save(run_dir: &Path, algo: &Algo, state: &TrainState, keep: usize) -> Result<PathBuf> {
    let dir = run_dir.join("checkpoints").join(format!("{:08}", state.iteration));
    let model = algo.exploit.to_safetensors().context("serialising πi")?;
    let state = TrainState { exploit_shuffle: Some(RngState::of(algo.exploit.shuffle_rng())), ..state.clone() };
    let json = serde_json::to_vec_pretty(&state)?;
    write_atomically(&dir, &[("exploit.safetensors", &model), ("state.json", &json)])?;
    prune(run_dir, keep)?;
    Ok(dir)
}

fn list(run_dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let root = run_dir.join("checkpoints");
    let mut out = Vec::new();
    if !root.exists() {
        return Ok(out);
    }
    for entry in std::fs::read_dir(&root).with_context(|| format!("listing {}", root.display()))? {
        let path = entry?.path();
        let it = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.parse::<u64>().ok());
        if let Some(it) = it.filter(|_| path.join("state.json").exists()) {
            out.push((it, path));
        }
    }
    out.sort();
    Ok(out)
}

fn prune(run_dir: &Path, keep: usize) -> Result<()> {
    let all = list(run_dir)?;
    for (_, path) in all.iter().take(all.len().saturating_sub(keep.max(1))) {
        std::fs::remove_dir_all(path).with_context(|| format!("pruning {}", path.display()))?;
    }
    Ok(())
}

/// The newest complete checkpoint of a run, if any.
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    Ok(list(run_dir)?.pop().map(|(_, p)| p))
}

/// Restores the algorithm and counters from a checkpoint folder.
pub fn load(dir: &Path, cfg: &Config) -> Result<(Algo, TrainState)> {
    let state_path = dir.join("state.json");
    let state: TrainState = serde_json::from_slice(
        &std::fs::read(&state_path).with_context(|| format!("reading {}", state_path.display()))?,
    )
    .with_context(|| format!("parsing {}", state_path.display()))?;
    if state.spaces.env_id != cfg.env.id {
        bail!("checkpoint {} is for {}, the config trains {}", dir.display(), state.spaces.env_id, cfg.env.id);
    }
    let mut algo = Algo::new(cfg, state.spaces.clone())?;
    let model_path = dir.join("exploit.safetensors");
    let bytes = std::fs::read(&model_path).with_context(|| format!("reading {}", model_path.display()))?;
    algo.exploit.load_safetensors(&bytes).with_context(|| format!("loading {}", model_path.display()))?;
    algo.obs_norm = state.obs_norm.clone();
    algo.reward_scalers = state.reward_scalers.clone();
    if let Some(rng) = &state.exploit_shuffle {
        algo.exploit.set_shuffle_rng(rng.restore()?);
    }
    Ok((algo, state))
}

/// Description of an exported policy, read by `valex.policy.load_exported` in Python.
#[derive(Debug, Serialize, Deserialize)]
pub struct ExportMeta {
    pub format: String,
    pub env_id: String,
    pub method: valex_protocol::Method,
    pub lambda: f32,
    pub version: u64,
    pub global_step: u64,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
    pub obs_mean: Vec<f64>,
    pub obs_var: Vec<f64>,
    pub obs_eps: f64,
    pub obs_clip: f32,
    /// Activation of each policy layer, first to last (the tensors are `policy.{i}.weight|bias`,
    /// weight shape (out, in), and `policy.log_std`).
    pub activations: Vec<String>,
}

pub const EXPORT_FORMAT: &str = "valex-policy-v1";

/// Writes `runs/<name>/policy/`: `exploit.safetensors` (πi and its value net) and `policy.json`.
pub fn export_policy(run_dir: &Path, algo: &Algo, version: u64, global_step: u64) -> Result<PathBuf> {
    let dir = run_dir.join("policy");
    let rms = &algo.obs_norm.rms;
    let meta = ExportMeta {
        format: EXPORT_FORMAT.into(),
        env_id: algo.spaces.env_id.clone(),
        method: algo.method,
        lambda: algo.lambda,
        version,
        global_step,
        obs_dim: algo.spaces.obs_dim,
        act_dim: algo.spaces.act_dim,
        act_low: algo.spaces.act_low.clone(),
        act_high: algo.spaces.act_high.clone(),
        obs_mean: rms.mean.clone(),
        obs_var: rms.var.clone(),
        obs_eps: algo.obs_norm.eps,
        obs_clip: algo.obs_norm.clip,
        activations: algo.exploit.ac.policy_layers().iter().map(|l| l.activation.name().to_string()).collect(),
    };
    let model = algo.exploit.ac.to_safetensors().context("serialising πi")?;
    write_atomically(&dir, &[("exploit.safetensors", &model), ("policy.json", &serde_json::to_vec_pretty(&meta)?)])?;
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn rng_state_restores_the_exact_stream_position() {
        let mut a = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..1001 {
            a.random::<u32>();
        }
        let mut b = RngState::of(&a).restore().unwrap();
        let xs: Vec<u64> = (0..8).map(|_| a.random()).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.random()).collect();
        assert_eq!(xs, ys);
    }
}
