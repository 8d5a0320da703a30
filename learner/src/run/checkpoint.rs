//! Checkpoints (`runs/<name>/checkpoints/<iteration>/`) and the exported policy
//! (`runs/<name>/policy/`). Both are written into a temporary folder and renamed into place, so
//! a crash never leaves half of one.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::method::{Algo, AlgoState, Saved, Spaces};
use crate::nn::load_tensors;

/// The run's counters a resumed run continues from (the algorithm's own state is
/// [`AlgoState`]; `state.json` holds both, side by side).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub iteration: u64,
    /// Version of the weights the next batch is collected under.
    pub version: u64,
    pub global_step: u64,
    pub wall_s: f64,
    pub spaces: Spaces,
    /// Iterations in a row whose exploit share reached `selector.stop_exploit_share`.
    #[serde(default)]
    pub exploit_streak: u64,
}

impl TrainState {
    /// A fresh run's state.
    pub fn new(spaces: Spaces) -> TrainState {
        TrainState { iteration: 0, version: 0, global_step: 0, wall_s: 0.0, spaces, exploit_streak: 0 }
    }
}

/// `state.json`: the run's counters and the algorithm's state in one flat object.
#[derive(Serialize, Deserialize)]
struct StateFile {
    #[serde(flatten)]
    run: TrainState,
    #[serde(flatten)]
    algo: AlgoState,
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
    // The rename is durable only once the folder holding it is: without this a power cut can
    // lose the newest checkpoint although every file in it was synced.
    std::fs::File::open(parent).and_then(|d| d.sync_all()).with_context(|| format!("syncing {}", parent.display()))?;
    Ok(())
}

/// Refuses state that is not finite, naming where: a checkpoint holding it would make every
/// resume of the run as poisoned as the run (docs/design.md §2 "Bad numbers").
fn check_finite(saved: &Saved) -> Result<()> {
    for (file, bytes) in &saved.files {
        for (name, t) in load_tensors(bytes)?.0 {
            if let Some(i) = t.data.iter().position(|x| !x.is_finite()) {
                bail!("{file}: {name}[{i}] = {} is not finite", t.data[i]);
            }
        }
    }
    let s = &saved.state;
    let norm = [("obs_norm", s.obs_norm.rms.first_bad())].into_iter();
    let scalers = [("reward_scalers", &s.reward_scalers), ("intrinsic_scalers", &s.intrinsic_scalers)]
        .into_iter()
        .chain([("gail_scalers", &s.gail_scalers)])
        .flat_map(|(what, by_actor)| by_actor.values().map(move |sc| (what, sc.first_bad())));
    if let Some((what, Some((field, i, x)))) = norm.chain(scalers).find(|(_, bad)| bad.is_some()) {
        bail!("state.json: {what}.{field}[{i}] = {x} is not finite");
    }
    Ok(())
}

/// Writes `checkpoints/<iteration>/`: the algorithm's files ([`Algo::state`]) and
/// `state.json`, then keeps the newest `keep`. State that is not finite is refused, and nothing
/// is written.
pub fn save(run_dir: &Path, algo: &Algo, state: &TrainState, keep: usize) -> Result<PathBuf> {
    let dir = run_dir.join("checkpoints").join(format!("{:08}", state.iteration));
    let saved = algo.state()?;
    check_finite(&saved).with_context(|| format!("refusing to write checkpoint {}", dir.display()))?;
    let json = serde_json::to_vec_pretty(&StateFile { run: state.clone(), algo: saved.state })?;
    let mut files: Vec<(&str, &[u8])> = saved.files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
    files.push(("state.json", &json));
    write_atomically(&dir, &files)?;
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
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("removing the unfinished checkpoint {}", path.display()))?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Restores from the newest checkpoint that loads; a newer one that does not (a damaged file, a
/// disk that filled mid-write before the rename was durable) is passed over with a warning naming
/// it and why. `Ok(None)`: the run has no complete checkpoint. Errs only when every one fails.
pub fn load_newest(run_dir: &Path, cfg: &Config) -> Result<Option<(PathBuf, Algo, TrainState)>> {
    let all = list(run_dir)?;
    let Some((_, oldest)) = all.first().cloned() else { return Ok(None) };
    let mut failures = Vec::new();
    for (_, dir) in all.into_iter().rev() {
        match load(&dir, cfg) {
            Ok((algo, state)) => {
                for (skipped, why) in &failures {
                    tracing::warn!(
                        "checkpoint {} is unreadable ({why}): resuming from the older {} instead",
                        Path::new(skipped).display(),
                        dir.display()
                    );
                }
                return Ok(Some((dir, algo, state)));
            }
            Err(e) => failures.push((dir.display().to_string(), format!("{e:#}"))),
        }
    }
    let (_, why) = failures.pop().expect("one failure per checkpoint");
    bail!("no checkpoint of {} loads (the oldest, {}: {why})", run_dir.display(), oldest.display())
}

/// Restores the algorithm and counters from a checkpoint folder.
pub fn load(dir: &Path, cfg: &Config) -> Result<(Algo, TrainState)> {
    let state_path = dir.join("state.json");
    let file: StateFile = serde_json::from_slice(
        &std::fs::read(&state_path).with_context(|| format!("reading {}", state_path.display()))?,
    )
    .with_context(|| format!("parsing {}", state_path.display()))?;
    let state = file.run;
    if state.spaces.env_id != cfg.env.id {
        bail!("checkpoint {} is for {}, the config trains {}", dir.display(), state.spaces.env_id, cfg.env.id);
    }
    if let Some(want) = cfg.env.obs_layout.as_ref().filter(|w| **w != state.spaces.obs_layout) {
        bail!(
            "checkpoint {} has observation layout {:?}, the config's env.obs_layout is {want:?}",
            dir.display(),
            state.spaces.obs_layout
        );
    }
    let mut algo = Algo::new(cfg, state.spaces.clone())?;
    let read = |name: &str| -> Result<Vec<u8>> {
        let path = dir.join(name);
        std::fs::read(&path).with_context(|| {
            format!("reading {} (a checkpoint of method {:?} needs it)", path.display(), cfg.run.method)
        })
    };
    algo.restore(&file.algo, read).with_context(|| format!("restoring from {}", dir.display()))?;
    Ok((algo, state))
}

/// Writes `runs/<name>/policy/`: what [`Algo::export`] gives, renamed into place.
pub fn export_policy(run_dir: &Path, algo: &Algo, version: u64, global_step: u64) -> Result<PathBuf> {
    let dir = run_dir.join("policy");
    let files = algo.export(version, global_step)?;
    let refs: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
    write_atomically(&dir, &refs)?;
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::batch::Batch;
    use valex_protocol::Rollout;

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
        Spaces {
            env_id: "Test-v0".into(),
            obs_dim: 3,
            obs_layout: String::new(),
            act_dim: 2,
            act_low: vec![-1.0; 2],
            act_high: vec![1.0; 2],
        }
    }

    fn batch(v: u64) -> Batch {
        let (t, k, d, a) = (16usize, 2usize, 3usize, 2usize);
        let f = |n: usize, s: f32| -> Vec<f32> {
            (0..n).map(|i| s * (((i * 7919 + v as usize) % 13) as f32 / 6.5 - 1.0)).collect()
        };
        let r = Rollout {
            actor_id: "a0".into(),
            policy_version: v,
            chunk_seq: v,
            t: t as u32,
            k: k as u32,
            obs_dim: d as u32,
            act_dim: a as u32,
            obs: f((t + 1) * k * d, 2.0),
            actions: f(t * k * a, 1.5),
            behavior_logp: f(t * k, 1.0).iter().map(|x| x - 2.0).collect(),
            selected: (0..t * k).map(|i| (i % 3 == 0) as u8).collect(),
            kl: f(t * k, 0.5).iter().map(|x| x.abs()).collect(),
            rewards: f(t * k, 1.0),
            terminated: vec![0; t * k],
            truncated: (0..t * k).map(|i| (i == 20) as u8).collect(),
            final_obs: f(d, 2.0),
        };
        Batch::assemble(std::slice::from_ref(&r), v)
    }

    #[test]
    fn a_saved_run_loads_its_counters_and_algorithm_and_its_state_json_stays_flat() {
        let cfg = config();
        let mut a = Algo::new(&cfg, spaces()).unwrap();
        a.update(&batch(0), 0, 0.0).unwrap();
        let state = TrainState { iteration: 1, version: 1, global_step: 32, ..TrainState::new(spaces()) };
        let dir = std::env::temp_dir().join(format!("valex-ck-{}", std::process::id()));
        let saved = save(&dir, &a, &state, 3).unwrap();
        for f in ["exploit.safetensors", "explore.safetensors", "icm.safetensors", "state.json"] {
            assert!(saved.join(f).exists(), "{f}");
        }
        // One flat object, as written before AlgoState existed: older checkpoints keep loading.
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(saved.join("state.json")).unwrap()).unwrap();
        for key in
            ["iteration", "spaces", "obs_norm", "reward_scalers", "exploit_shuffle", "icm_shuffle", "exploit_streak"]
        {
            assert!(json.get(key).is_some(), "state.json lacks {key}: {json}");
        }
        let (mut b, st) = load(&saved, &cfg).unwrap();
        assert_eq!((st.iteration, st.version, st.global_step), (1, 1, 32));
        // A config that names another observation layout than the checkpoint's is refused, naming both.
        let mut other = cfg.clone();
        other.env.obs_layout = Some("pos:1,vel:2".into());
        let e = format!("{:#}", load(&saved, &other).err().expect("a checkpoint of another layout loaded"));
        assert!(e.contains("layout \"\"") && e.contains("\"pos:1,vel:2\""), "{e}");
        let untimed = |mut s: crate::method::UpdateStats| {
            s.timings.clear();
            serde_json::to_string(&s).unwrap()
        };
        assert_eq!(untimed(a.update(&batch(1), 1, 0.5).unwrap()), untimed(b.update(&batch(1), 1, 0.5).unwrap()));
        // A missing component file is named with the folder it was looked for in.
        std::fs::remove_file(saved.join("icm.safetensors")).unwrap();
        let e = load(&saved, &cfg).err().expect("a checkpoint without its ICM loaded");
        assert!(format!("{e:#}").contains("icm.safetensors") && format!("{e:#}").contains("method M2"), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Before: the newest checkpoint was the only one tried, so one damaged file ended the run's
    /// history although older checkpoints were intact.
    #[test]
    fn a_damaged_newest_checkpoint_falls_back_to_the_one_before() {
        let cfg = config();
        let mut a = Algo::new(&cfg, spaces()).unwrap();
        let run = std::env::temp_dir().join(format!("valex-fallback-{}", std::process::id()));
        let mut saved = Vec::new();
        for it in 1..=2u64 {
            a.update(&batch(it - 1), it - 1, 0.0).unwrap();
            let state = TrainState { iteration: it, version: it, global_step: 32 * it, ..TrainState::new(spaces()) };
            saved.push(save(&run, &a, &state, 3).unwrap());
        }
        std::fs::write(saved[1].join("exploit.safetensors"), b"not a tensor file").unwrap();
        let (dir, _, state) = load_newest(&run, &cfg).unwrap().expect("the older checkpoint loads");
        assert_eq!((dir, state.iteration), (saved[0].clone(), 1));
        std::fs::remove_file(saved[0].join("state.json")).unwrap();
        std::fs::write(saved[0].join("state.json"), b"{").unwrap();
        let e = format!("{:#}", load_newest(&run, &cfg).err().expect("no checkpoint loads"));
        assert!(e.contains("no checkpoint of") && e.contains("00000001"), "{e}");
        std::fs::remove_dir_all(&run).unwrap();
        assert!(load_newest(&run, &cfg).unwrap().is_none(), "no checkpoints at all: None");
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
        assert_eq!(list(&run).unwrap(), [(4, root.join("00000004"))]);
        assert_eq!(remove_leftovers(&run).unwrap(), 1);
        assert!(!root.join(".tmp-00000006-4242").exists() && root.join("00000004").exists());
        assert_eq!(remove_leftovers(&run).unwrap(), 0);
        std::fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn non_finite_state_is_never_written() {
        let a = Algo::new(&config(), spaces()).unwrap();
        let dir = std::env::temp_dir().join(format!("valex-ck-nan-{}", std::process::id()));
        let state = TrainState::new(spaces());
        let mut saved = a.state().unwrap();
        assert!(check_finite(&saved).is_ok());
        // Before: an observation of 1e25 made var ∞ and every later checkpoint carried it.
        saved.state.obs_norm.rms.var[1] = f64::INFINITY;
        let e = check_finite(&saved).unwrap_err().to_string();
        assert!(e.contains("obs_norm.var[1] = inf"), "{e}");
        let mut saved = a.state().unwrap();
        let nan = [f32::NAN];
        saved.files[0].1 = crate::nn::save_tensors(&[("w".into(), vec![1], &nan[..])], Default::default()).unwrap();
        let e = check_finite(&saved).unwrap_err().to_string();
        assert!(e.contains("w[0] = NaN"), "{e}");
        // A good state is written as before.
        assert!(save(&dir, &a, &state, 1).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
