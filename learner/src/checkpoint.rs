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
    /// Return scalers of the GAIL stream (M3), by actor.
    #[serde(default)]
    pub gail_scalers: BTreeMap<String, RewardScaler>,
    /// Minibatch-shuffle generators of πi, πe, the ICM and the discriminator (which also draws
    /// the demonstration pairs), so a resumed run shuffles as an uninterrupted one.
    #[serde(default)]
    pub exploit_shuffle: Option<RngState>,
    #[serde(default)]
    pub explore_shuffle: Option<RngState>,
    #[serde(default)]
    pub icm_shuffle: Option<RngState>,
    #[serde(default)]
    pub gail_shuffle: Option<RngState>,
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
            gail_scalers: BTreeMap::new(),
            exploit_shuffle: None,
            explore_shuffle: None,
            icm_shuffle: None,
            gail_shuffle: None,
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
/// M2/M3 also `explore.safetensors` (πe, Ve) and `icm.safetensors`, for M3 `gail.safetensors`
/// (the discriminator), and `state.json`.
pub fn save(run_dir: &Path, algo: &Algo, state: &TrainState, keep: usize) -> Result<PathBuf> {
    let dir = run_dir.join("checkpoints").join(format!("{:08}", state.iteration));
    let mut files = vec![("exploit.safetensors", algo.exploit.to_safetensors().context("serialising πi")?)];
    if let Some(pe) = &algo.explore {
        files.push(("explore.safetensors", pe.to_safetensors().context("serialising πe")?));
    }
    if let Some(icm) = &algo.icm {
        files.push(("icm.safetensors", icm.to_safetensors().context("serialising the ICM")?));
    }
    if let Some(im) = &algo.gail {
        files.push(("gail.safetensors", im.gail.to_safetensors().context("serialising the discriminator")?));
    }
    let state = TrainState {
        obs_norm: algo.obs_norm.clone(),
        reward_scalers: algo.extrinsic_scalers.clone(),
        intrinsic_scalers: algo.intrinsic_scalers.clone(),
        gail_scalers: algo.gail_scalers.clone(),
        exploit_shuffle: Some(RngState::of(algo.exploit.shuffle_rng())),
        explore_shuffle: algo.explore.as_ref().map(|pe| RngState::of(pe.shuffle_rng())),
        icm_shuffle: algo.icm.as_ref().map(|icm| RngState::of(icm.shuffle_rng())),
        gail_shuffle: algo.gail.as_ref().map(|im| RngState::of(im.gail.rng())),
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

/// Removes the temporary folders (`checkpoints/.tmp-*`) of checkpoint writes that never
/// finished: a learner killed mid-write leaves one, and only complete folders may be resumed from.
/// Returns how many it removed.
pub fn remove_leftovers(run_dir: &Path) -> Result<usize> {
    let root = run_dir.join("checkpoints");
    if !root.exists() {
        return Ok(0);
    }
    let mut removed = 0;
    for entry in std::fs::read_dir(&root).with_context(|| format!("listing {}", root.display()))? {
        let path = entry?.path();
        if path.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(".tmp-")) {
            std::fs::remove_dir_all(&path).with_context(|| format!("removing the unfinished checkpoint {}", path.display()))?;
            removed += 1;
        }
    }
    Ok(removed)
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
    if let Some(im) = algo.gail.as_mut() {
        im.gail.load_safetensors(&read("gail.safetensors")?).with_context(|| loading("gail.safetensors"))?;
        if let Some(rng) = &state.gail_shuffle {
            im.gail.set_rng(rng.restore()?);
        }
    }
    algo.obs_norm = state.obs_norm.clone();
    algo.extrinsic_scalers = state.reward_scalers.clone();
    algo.intrinsic_scalers = state.intrinsic_scalers.clone();
    algo.gail_scalers = state.gail_scalers.clone();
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

    #[test]
    fn an_unfinished_write_is_never_resumed_from_and_is_removed() {
        let run = std::env::temp_dir().join(format!("valex-leftover-{}", std::process::id()));
        let root = run.join("checkpoints");
        for (name, complete) in [("00000004", true), (".tmp-00000006-4242", true), ("00000008", false)] {
            std::fs::create_dir_all(root.join(name)).unwrap();
            if complete {
                std::fs::write(root.join(name).join("state.json"), b"{}").unwrap();
            }
        }
        // A killed write leaves the temporary folder (even with its state.json) and maybe a
        // numbered folder without state.json: neither counts.
        assert_eq!(latest(&run).unwrap(), Some(root.join("00000004")));
        assert_eq!(remove_leftovers(&run).unwrap(), 1);
        assert!(!root.join(".tmp-00000006-4242").exists() && root.join("00000004").exists());
        assert_eq!(remove_leftovers(&run).unwrap(), 0);
        std::fs::remove_dir_all(&run).unwrap();
    }
}

#[cfg(test)]
mod m2_tests {
    //! Every M2 and M3 component survives a checkpoint: an update on one fixed batch after save
    //! and load equals the same update without them, to the bit.
    use super::*;
    use crate::algo::UpdateStats;
    use crate::buffer::Batch;
    use rand::Rng;
    use valex_protocol::Rollout;

    const D: usize = 3;
    const A: usize = 2;

    fn config() -> Config {
        let c = Config::parse(
            "[run]\nname = \"ck\"\nmethod = \"m2\"\nseed = 5\ntotal_steps = 4096\n[env]\nid = \"Test-v0\"\n\
             [ppo]\nnum_minibatches = 4\nupdate_epochs = 2\nhidden = [8]\n[icm]\nminibatch_size = 16\nepochs = 2\n",
        )
        .unwrap();
        c.validate().unwrap();
        c
    }

    fn spaces() -> Spaces {
        Spaces { env_id: "Test-v0".into(), obs_dim: D, act_dim: A, act_low: vec![-1.0; A], act_high: vec![1.0; A] }
    }

    /// A chunk of version `v` with random content, a termination and a truncation in it.
    fn batch(v: u64, seed: u64) -> Batch {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (t, k) = (16usize, 2usize);
        let mut f = |n: usize, s: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-s..s)).collect() };
        let mut terminated = vec![0u8; t * k];
        let mut truncated = vec![0u8; t * k];
        terminated[5] = 1;
        truncated[20] = 1;
        let r = Rollout {
            actor_id: "a0".into(),
            policy_version: v,
            chunk_seq: v,
            t: t as u32,
            k: k as u32,
            obs_dim: D as u32,
            act_dim: A as u32,
            obs: f((t + 1) * k * D, 2.0),
            actions: f(t * k * A, 1.5),
            behavior_logp: f(t * k, 1.0).iter().map(|x| x - 2.0).collect(),
            selected: (0..t * k).map(|i| (i % 3 == 0) as u8).collect(),
            kl: f(t * k, 0.5).iter().map(|x| x.abs()).collect(),
            rewards: f(t * k, 1.0),
            terminated,
            truncated,
            final_obs: f(2 * D, 2.0),
        };
        Batch::assemble(std::slice::from_ref(&r), v)
    }

    fn untimed(mut s: UpdateStats) -> String {
        s.timings.clear();
        serde_json::to_string(&s).unwrap()
    }

    /// M3 on demonstrations written into `dir`.
    fn m3_config(dir: &Path) -> Config {
        std::fs::create_dir_all(dir).unwrap();
        let demos = dir.join("demos.npz");
        crate::demos::testing::simple(&demos, "Test-v0", 40, D, A, &|i| ((i * 7919) % 13) as f32 * 0.2 - 1.0);
        let mut c = config();
        c.run.method = valex_protocol::Method::M3;
        c.gail.demos = Some(demos);
        c.gail.minibatch_size = 8;
        c.validate().unwrap();
        c
    }

    #[test]
    fn checkpoint_round_trip_restores_every_m3_component() {
        let dir = std::env::temp_dir().join(format!("valex-ck3-{}", std::process::id()));
        let cfg = m3_config(&dir);
        let mut a = Algo::new(&cfg, spaces()).unwrap();
        assert!(a.gail.is_some());
        let s0 = a.update(&batch(0, 1), 0, 0.0).unwrap();
        let g = s0.gail.expect("M3 trains the discriminator");
        assert!(g.minibatches == 4 && g.loss.is_finite(), "{g:?}");
        let names: Vec<String> = s0.scalars().into_iter().map(|(k, _)| k).collect();
        for k in ["gail/loss", "gail/expert_accuracy", "gail/reward_scaled_mean", "time/update/gail", "icm/forward_loss"] {
            assert!(names.iter().any(|n| n == k), "{k} missing from {names:?}");
        }
        let state = TrainState { iteration: 1, version: 1, global_step: 32, ..TrainState::new(spaces(), a.obs_norm.clone()) };
        let saved = save(&dir.join("run"), &a, &state, 3).unwrap();
        assert!(saved.join("gail.safetensors").exists());
        let (mut b, _) = load(&saved, &cfg).unwrap();
        let next = batch(1, 2);
        assert_eq!(untimed(a.update(&next, 1, 0.5).unwrap()), untimed(b.update(&next, 1, 0.5).unwrap()));
        assert_eq!(a.gail.as_ref().unwrap().gail.disc, b.gail.as_ref().unwrap().gail.disc);
        assert_eq!(a.gail_scalers, b.gail_scalers);
        assert_eq!(a.exploit.ac, b.exploit.ac);
        // An M2 checkpoint cannot be resumed as M3: the error names the missing file.
        let m2 = save(&dir.join("m2"), &Algo::new(&config(), spaces()).unwrap(), &state, 3).unwrap();
        let e = load(&m2, &cfg).err().expect("M2 checkpoint loaded as M3");
        assert!(format!("{e:#}").contains("gail.safetensors"), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn m3_refuses_demonstrations_of_another_env_or_shape() {
        let dir = std::env::temp_dir().join(format!("valex-ck3d-{}", std::process::id()));
        let cfg = m3_config(&dir);
        let other = Spaces { env_id: "Other-v0".into(), ..spaces() };
        let e = Algo::new(&cfg, other).err().unwrap();
        assert!(format!("{e:#}").contains("recorded on Test-v0"), "{e:#}");
        let wide = Spaces { obs_dim: D + 1, ..spaces() };
        let e = Algo::new(&cfg, wide).err().unwrap();
        assert!(format!("{e:#}").contains("environment's are 4 and 2"), "{e:#}");
        let mut none = cfg.clone();
        none.gail.demos = None;
        assert!(format!("{:#}", none.validate().unwrap_err()).contains("gail.demos"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn checkpoint_round_trip_restores_every_m2_component() {
        let cfg = config();
        let mut a = Algo::new(&cfg, spaces()).unwrap();
        assert!(a.explore.is_some() && a.icm.is_some());
        a.update(&batch(0, 1), 0, 0.0).unwrap();
        let state = TrainState { iteration: 1, version: 1, global_step: 32, ..TrainState::new(spaces(), a.obs_norm.clone()) };
        let dir = std::env::temp_dir().join(format!("valex-ck-{}", std::process::id()));
        let saved = save(&dir, &a, &state, 3).unwrap();
        for f in ["exploit.safetensors", "explore.safetensors", "icm.safetensors", "state.json"] {
            assert!(saved.join(f).exists(), "{f}");
        }
        let (mut b, st) = load(&saved, &cfg).unwrap();
        assert_eq!((st.iteration, st.version, st.global_step), (1, 1, 32));
        let next = batch(1, 2);
        let sa = a.update(&next, 1, 0.5).unwrap();
        let sb = b.update(&next, 1, 0.5).unwrap();
        assert_eq!(untimed(sa), untimed(sb));
        assert_eq!(a.exploit.ac, b.exploit.ac);
        assert_eq!(a.explore.as_ref().unwrap().ac, b.explore.as_ref().unwrap().ac);
        assert_eq!(a.icm.as_ref().unwrap().model, b.icm.as_ref().unwrap().model);
        assert_eq!(a.obs_norm, b.obs_norm);
        assert_eq!(a.extrinsic_scalers, b.extrinsic_scalers);
        assert_eq!(a.intrinsic_scalers, b.intrinsic_scalers);
        // Parameters alone (fresh optimisers and shuffles) give another update: the check has teeth.
        let (mut c, _) = load(&saved, &cfg).unwrap();
        let fresh = Algo::new(&cfg, spaces()).unwrap();
        c.exploit = crate::ppo::PpoLearner::from_model(c.exploit.ac.clone(), cfg.ppo.clone(), 77);
        c.icm = fresh.icm.map(|mut i| {
            i.model = c.icm.as_ref().unwrap().model.clone();
            i
        });
        c.update(&next, 1, 0.5).unwrap();
        assert_ne!(c.exploit.ac, a.exploit.ac);
        assert_ne!(c.icm.as_ref().unwrap().model, a.icm.as_ref().unwrap().model);
        // An M1 checkpoint cannot be resumed as M2: the error names the missing file.
        let m1 = Config { run: crate::config::RunConfig { method: valex_protocol::Method::M1, ..cfg.run.clone() }, ..cfg.clone() };
        let m1_saved = save(&dir.join("m1"), &Algo::new(&m1, spaces()).unwrap(), &state, 3).unwrap();
        let e = load(&m1_saved, &cfg).err().expect("M1 checkpoint loaded as M2");
        assert!(format!("{e:#}").contains("explore.safetensors"), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn identical_seeds_would_never_exploit_so_components_draw_their_own() {
        let cfg = config();
        let a = Algo::new(&cfg, spaces()).unwrap();
        let pe = &a.explore.as_ref().unwrap().ac;
        assert_ne!(a.exploit.ac.policy, pe.policy, "πe draws its own seed");
        let same = crate::ppo::ActorCritic::new(D, A, &cfg.ppo.hidden, cfg.run.seed).unwrap();
        assert_eq!(same, a.exploit.ac, "πi keeps the run seed");
        let obs = vec![0.3f32; 4 * D];
        let kl = crate::selector::divergences(&a.exploit.ac, &same, &obs, 4, &mut crate::nn::MlpWork::default()).unwrap();
        assert!(kl.iter().all(|&d| crate::selector::choose(d, cfg.selector.lambda) == crate::selector::EXPLORE));
    }

    #[test]
    fn own_policy_data_trains_each_policy_on_its_own_steps() {
        let cfg = Config { selector: crate::config::SelectorConfig { policy_data: crate::config::PolicyData::Own, ..Default::default() }, ..config() };
        let mut a = Algo::new(&cfg, spaces()).unwrap();
        let b = batch(0, 3);
        let s = a.update(&b, 0, 0.0).unwrap();
        let explore = b.selected.iter().filter(|&&x| x == 1).count();
        assert_eq!(s.exploit.samples, b.len() - explore);
        assert_eq!(s.explore.unwrap().samples, explore);
        let all = Algo::new(&config(), spaces()).unwrap().update(&b, 0, 0.0).unwrap();
        assert_eq!((all.exploit.samples, all.explore.unwrap().samples), (b.len(), b.len()));
    }
}
