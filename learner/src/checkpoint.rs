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
    /// Return scalers of the extrinsic stream (πi), by actor.
    pub reward_scalers: BTreeMap<String, RewardScaler>,
    /// Return scalers of the intrinsic stream (πe, M2/M3), by actor.
    #[serde(default)]
    pub intrinsic_scalers: BTreeMap<String, RewardScaler>,
    /// Minibatch-shuffle generators of πi, πe and the ICM, so a resumed run shuffles as an
    /// uninterrupted one.
    #[serde(default)]
    pub exploit_shuffle: Option<RngState>,
    #[serde(default)]
    pub explore_shuffle: Option<RngState>,
    #[serde(default)]
    pub icm_shuffle: Option<RngState>,
    /// Iterations in a row whose exploit share reached `selector.stop_exploit_share`.
    #[serde(default)]
    pub exploit_streak: u64,
}

impl TrainState {
    /// A fresh run's state.
    pub fn new(spaces: Spaces, obs_norm: ObsNormalizer) -> TrainState {
        TrainState {
            iteration: 0,
            version: 0,
            global_step: 0,
            wall_s: 0.0,
            spaces,
            obs_norm,
            reward_scalers: BTreeMap::new(),
            intrinsic_scalers: BTreeMap::new(),
            exploit_shuffle: None,
            explore_shuffle: None,
            icm_shuffle: None,
            exploit_streak: 0,
        }
    }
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

/// Writes `checkpoints/<iteration>/`: `exploit.safetensors` (πi, Vi and their Adam state), for
/// M2/M3 also `explore.safetensors` (πe, Ve) and `icm.safetensors`, and `state.json`.
pub fn save(run_dir: &Path, algo: &Algo, state: &TrainState, keep: usize) -> Result<PathBuf> {
    let dir = run_dir.join("checkpoints").join(format!("{:08}", state.iteration));
    let mut files = vec![("exploit.safetensors", algo.exploit.to_safetensors().context("serialising πi")?)];
    if let Some(pe) = &algo.explore {
        files.push(("explore.safetensors", pe.to_safetensors().context("serialising πe")?));
    }
    if let Some(icm) = &algo.icm {
        files.push(("icm.safetensors", icm.to_safetensors().context("serialising the ICM")?));
    }
    let state = TrainState {
        obs_norm: algo.obs_norm.clone(),
        reward_scalers: algo.extrinsic_scalers.clone(),
        intrinsic_scalers: algo.intrinsic_scalers.clone(),
        exploit_shuffle: Some(RngState::of(algo.exploit.shuffle_rng())),
        explore_shuffle: algo.explore.as_ref().map(|pe| RngState::of(pe.shuffle_rng())),
        icm_shuffle: algo.icm.as_ref().map(|icm| RngState::of(icm.shuffle_rng())),
        ..state.clone()
    };
    files.push(("state.json", serde_json::to_vec_pretty(&state)?));
    let refs: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
    write_atomically(&dir, &refs)?;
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
    let read = |name: &str| -> Result<Vec<u8>> {
        let path = dir.join(name);
        std::fs::read(&path).with_context(|| {
            format!("reading {} (a checkpoint of method {:?} needs it)", path.display(), cfg.run.method)
        })
    };
    let loading = |name: &str| format!("loading {}", dir.join(name).display());
    algo.exploit.load_safetensors(&read("exploit.safetensors")?).with_context(|| loading("exploit.safetensors"))?;
    if let Some(rng) = &state.exploit_shuffle {
        algo.exploit.set_shuffle_rng(rng.restore()?);
    }
    if let Some(pe) = algo.explore.as_mut() {
        pe.load_safetensors(&read("explore.safetensors")?).with_context(|| loading("explore.safetensors"))?;
        if let Some(rng) = &state.explore_shuffle {
            pe.set_shuffle_rng(rng.restore()?);
        }
    }
    if let Some(icm) = algo.icm.as_mut() {
        icm.load_safetensors(&read("icm.safetensors")?).with_context(|| loading("icm.safetensors"))?;
        if let Some(rng) = &state.icm_shuffle {
            icm.set_shuffle_rng(rng.restore()?);
        }
    }
    algo.obs_norm = state.obs_norm.clone();
    algo.extrinsic_scalers = state.reward_scalers.clone();
    algo.intrinsic_scalers = state.intrinsic_scalers.clone();
    Ok((algo, state))
}

/// Description of an exported policy, read by `valex.exported.load_policy` in Python.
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
    /// M2/M3: πe's layer activations; its tensors are in `explore.safetensors`, same names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub explore_activations: Option<Vec<String>>,
}

fn activation_names(ac: &crate::ppo::ActorCritic) -> Vec<String> {
    ac.policy_layers().iter().map(|l| l.activation.name().to_string()).collect()
}

pub const EXPORT_FORMAT: &str = "valex-policy-v1";

/// Writes `runs/<name>/policy/`: `exploit.safetensors` (πi and its value net), for M2/M3 also
/// `explore.safetensors` (πe and its value net), and `policy.json`.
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
        activations: activation_names(&algo.exploit.ac),
        explore_activations: algo.explore.as_ref().map(|pe| activation_names(&pe.ac)),
    };
    let mut files = vec![("exploit.safetensors", algo.exploit.ac.to_safetensors().context("serialising πi")?)];
    if let Some(pe) = &algo.explore {
        files.push(("explore.safetensors", pe.ac.to_safetensors().context("serialising πe")?));
    }
    files.push(("policy.json", serde_json::to_vec_pretty(&meta)?));
    let refs: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
    write_atomically(&dir, &refs)?;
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
