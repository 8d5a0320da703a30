//! Experiment configuration: one TOML file (`configs/*.toml`), CLI overrides on top, written back
//! resolved to `runs/<name>/config.toml`. Unknown keys are errors, so a typo never silently
//! trains with a default.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use valex_protocol::Method;

mod curiosity;
mod guard;
mod improving;
mod method;
pub mod variant;
pub use curiosity::*;
pub use guard::{GuardConfig, MAX_BOUND};
pub use improving::ImprovingConfig;
pub use method::*;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub run: RunConfig,
    pub env: EnvConfig,
    #[serde(default)]
    pub rollout: RolloutConfig,
    #[serde(default)]
    pub ppo: PpoConfig,
    #[serde(default)]
    pub reward: RewardConfig,
    #[serde(default)]
    pub selector: SelectorConfig,
    /// What πe learns from besides the curiosity reward (M2, M3).
    #[serde(default)]
    pub explore: ExploreConfig,
    /// Self-imitation learning for πi.
    #[serde(default)]
    pub sil: SilConfig,
    /// Replacements for the above while πi's return improves (M2, M3).
    #[serde(default)]
    pub improving: ImprovingConfig,
    /// A curiosity bonus on πi's own objective (M1: PPO + ICM, PPO + RND).
    #[serde(default)]
    pub bonus: BonusConfig,
    /// The curiosity module of M2/M3 (πe's reward) and of `bonus.kind = "icm"`.
    #[serde(default)]
    pub icm: IcmConfig,
    /// Random network distillation, for `bonus.kind = "rnd"` and `explore.intrinsic = "rnd"`.
    #[serde(default)]
    pub rnd: RndConfig,
    /// The discriminator of M3 (an imitation term in πi's reward).
    #[serde(default)]
    pub gail: GailConfig,
    #[serde(default)]
    pub snapshots: SnapshotConfig,
    #[serde(default)]
    pub visits: VisitsConfig,
    #[serde(default)]
    pub eval: EvalConfig,
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    #[serde(default)]
    pub transport: TransportConfig,
    #[serde(default)]
    pub actors: ActorsConfig,
    /// Bounds on what actors send and when bad numbers stop the run.
    #[serde(default)]
    pub guard: GuardConfig,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Run name: key namespace `valex/<name>/...` and default folder `runs/<name>`.
    pub name: String,
    #[serde(default = "default_method")]
    pub method: Method,
    #[serde(default)]
    pub seed: u64,
    /// Environment steps to train for (all actors together).
    pub total_steps: u64,
    /// Defaults to `runs/<name>`.
    #[serde(default)]
    pub dir: Option<PathBuf>,
    /// The variants (`--variant`, [`variant`]) merged over the preset, in order: the run's label
    /// in `valex report`. Written by the learner; empty for a preset as it is.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub variants: Vec<String>,
}

fn default_method() -> Method {
    Method::M1
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Gymnasium id (Box, Dict or Tuple observations that flatten to a Box; Box actions), e.g.
    /// `Hopper-v5`, `dm_control/cartpole-swingup_sparse-v0`, `PointMaze_Medium-v3`.
    pub id: String,
    /// What steps the actors' envs: gymnasium (default) or envpool (the ids in [`ENVPOOL_IDS`]).
    #[serde(default)]
    pub backend: EnvBackend,
    /// The observation layout every actor's Hello must state (`valex_protocol::layout`; `""`
    /// for a Box). Unset: the first accepted actor's, which the run's `config.toml` then records.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_layout: Option<String>,
}

/// The environment engine of the actors (`valex-actor --backend`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum EnvBackend {
    /// Gymnasium envs, stepped one by one in Python (`SameStepVectorEnv`).
    #[default]
    Gymnasium,
    /// EnvPool: the actor's K envs as one batch stepped in C++ (`pip install valex[envpool]`).
    Envpool,
}

impl EnvBackend {
    /// The value of the actor's `--backend`.
    pub fn name(self) -> &'static str {
        [("gymnasium", EnvBackend::Gymnasium), ("envpool", EnvBackend::Envpool)].iter().find(|x| x.1 == self).unwrap().0
    }
}

/// The ids the envpool backend accepts: EnvPool's MuJoCo tasks under their Gymnasium v5 names.
/// Must equal `ENVPOOL_IDS` in actor-py/valex/envs.py (tests/test_envpool.py checks it).
pub const ENVPOOL_IDS: &[&str] = &["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5"];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Each actor sends one chunk per policy version and waits: exact on-policy, reproducible.
    Sync,
    /// Actors never wait; chunks up to `max_policy_lag` versions old are used.
    Async,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RolloutConfig {
    /// Steps per PPO update, all actors together (CleanRL: 1 env × 2048).
    pub batch_steps: u64,
    /// Actors the batch is shared among (with `--local-actors N` this is N).
    pub actors: u32,
    /// K, environments per actor.
    pub envs_per_actor: u32,
    pub mode: Mode,
    /// Async mode: oldest accepted chunk, in versions behind the current one.
    pub max_policy_lag: u64,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        RolloutConfig { batch_steps: 2048, actors: 1, envs_per_actor: 1, mode: Mode::Sync, max_policy_lag: 2 }
    }
}

impl RolloutConfig {
    /// T, steps per environment per chunk: the batch split evenly over actors × envs.
    pub fn steps_per_chunk(&self) -> Result<u32> {
        let lanes = self.actors as u64 * self.envs_per_actor as u64;
        if lanes == 0 {
            bail!("rollout.actors and rollout.envs_per_actor must be at least 1");
        }
        if self.batch_steps % lanes != 0 || self.batch_steps < lanes {
            bail!(
                "rollout.batch_steps = {} does not split evenly over {} actors × {} envs",
                self.batch_steps,
                self.actors,
                self.envs_per_actor
            );
        }
        u32::try_from(self.batch_steps / lanes).context("steps per chunk exceed u32")
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Deterministic evaluation every this many iterations (0: only at the end).
    pub every_iterations: u64,
    /// Episodes (trials) per evaluation; 50 as the paper's success rates (the MuJoCo presets
    /// use 10 of their long episodes).
    pub episodes: u32,
    /// Seconds to wait for an evaluation's episodes.
    pub timeout_s: u64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig { every_iterations: 0, episodes: 50, timeout_s: 600 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Write a checkpoint every this many iterations (0: only at the end).
    pub every_iterations: u64,
    /// Checkpoints kept (oldest deleted first).
    pub keep: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        CheckpointConfig { every_iterations: 50, keep: 3 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorsConfig {
    /// Actor processes the learner starts itself on loopback (`--local-actors`).
    pub local: u32,
    /// Python interpreter for local actors; default: `.venv/bin/python` under the working
    /// directory, then `python3`.
    pub python: Option<PathBuf>,
    /// Seconds without any message from the actors before the learner gives up.
    pub stall_timeout_s: u64,
}

impl Default for ActorsConfig {
    fn default() -> Self {
        ActorsConfig { local: 0, python: None, stall_timeout_s: 300 }
    }
}

impl Config {
    pub fn load(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
        Config::parse(&text).with_context(|| format!("in config {}", path.display()))
    }

    pub fn parse(text: &str) -> Result<Config> {
        let cfg: Config = toml::from_str(text)?;
        Ok(cfg)
    }

    /// The file with its variants merged over it (`--variant NAME`, [`variant`]), then the
    /// `--set KEY=VALUE` overrides (values in TOML syntax), then typed ones (`(key, value)`: the
    /// command line's flags), each replacing one key before the schema checks them all as one.
    pub fn load_with(
        path: &Path,
        variants: &[String],
        sets: &[String],
        typed: &[(&str, toml::Value)],
    ) -> Result<Config> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
        let mut doc: toml::Table = toml::from_str(&text).with_context(|| format!("in config {}", path.display()))?;
        for name in variants {
            let file = variant::find(name, path)?;
            variant::apply(&mut doc, name, &file).with_context(|| format!("--variant {name}"))?;
        }
        for set in sets {
            apply_set(&mut doc, set).with_context(|| format!("--set {set}"))?;
        }
        for (key, value) in typed {
            set_key(&mut doc, key, value.clone()).with_context(|| format!("setting {key}"))?;
        }
        toml::Value::Table(doc)
            .try_into()
            .with_context(|| format!("in config {} with its --variant and --set overrides", path.display()))
    }

    /// Checks what serde cannot: names usable as keys, values in range, the batch split.
    pub fn validate(&self) -> Result<()> {
        valex_protocol::keys::check_name("run.name", &self.run.name)?;
        if self.run.total_steps == 0 {
            bail!("run.total_steps must be at least 1");
        }
        if self.env.backend == EnvBackend::Envpool && !ENVPOOL_IDS.contains(&self.env.id.as_str()) {
            bail!(
                "env.backend = \"envpool\" has no {:?}: it steps {} only (use env.backend = \"gymnasium\" for other ids)",
                self.env.id, ENVPOOL_IDS.join(", ")
            );
        }
        if let Some(layout) = &self.env.obs_layout {
            valex_protocol::layout::parse(layout).map_err(|e| anyhow::anyhow!("env.obs_layout: {e}"))?;
        }
        self.rollout.steps_per_chunk()?;
        let p = &self.ppo;
        if !(p.learning_rate > 0.0 && p.learning_rate.is_finite()) {
            bail!("ppo.learning_rate must be a positive number, not {}", p.learning_rate);
        }
        if !(0.0..=1.0).contains(&p.gamma) || !(0.0..=1.0).contains(&p.gae_lambda) {
            bail!("ppo.gamma and ppo.gae_lambda must lie in [0, 1]");
        }
        if p.update_epochs == 0 || p.num_minibatches == 0 {
            bail!("ppo.update_epochs and ppo.num_minibatches must be at least 1");
        }
        if p.num_minibatches as u64 > self.rollout.batch_steps {
            bail!(
                "ppo.num_minibatches = {} exceeds rollout.batch_steps = {}",
                p.num_minibatches,
                self.rollout.batch_steps
            );
        }
        if !(p.init_log_std.is_finite() && (-5.0..=2.0).contains(&p.init_log_std)) {
            bail!("ppo.init_log_std must lie in [-5, 2], not {}", p.init_log_std);
        }
        if p.hidden.is_empty() || p.hidden.contains(&0) {
            bail!("ppo.hidden must list at least one positive layer width");
        }
        self.selector.validate()?;
        self.explore.validate()?;
        self.bonus.validate(self.run.method == Method::M1)?;
        self.rnd.validate()?;
        self.sil.validate()?;
        self.improving.validate(self.run.method, &self.selector, &self.explore, &self.sil)?;
        let (w_env, w_gail) = (self.reward.env_weight, self.reward.gail_weight);
        if !(w_env.is_finite() && w_gail.is_finite() && w_env >= 0.0 && w_gail >= 0.0) {
            bail!("reward.env_weight and reward.gail_weight must be non-negative numbers");
        }
        let g = &self.gail;
        if self.run.method == Method::M3 && g.demos.is_none() {
            bail!("method M3 needs expert demonstrations: set gail.demos to a .npz file from `valex record-expert`");
        }
        if g.hidden.is_empty() || g.hidden.contains(&0) {
            bail!("gail.hidden must list at least one positive layer width");
        }
        if !(g.learning_rate.is_finite() && g.learning_rate > 0.0) || g.epochs == 0 || g.minibatch_size == 0 {
            bail!("gail.learning_rate must be positive and gail.epochs, gail.minibatch_size at least 1");
        }
        let i = &self.icm;
        if i.feature_dim == 0 || i.encoder_hidden.contains(&0) || i.model_hidden.contains(&0) {
            bail!("icm.feature_dim and the icm hidden layer widths must be positive");
        }
        if !((0.0..=1.0).contains(&i.beta) && i.eta.is_finite() && i.eta > 0.0) {
            bail!("icm.beta must lie in [0, 1] and icm.eta be a positive number");
        }
        if !(i.learning_rate.is_finite() && i.learning_rate > 0.0) || i.epochs == 0 || i.minibatch_size == 0 {
            bail!("icm.learning_rate must be positive and icm.epochs, icm.minibatch_size at least 1");
        }
        self.snapshots.validate()?;
        self.guard.validate()?;
        if self.eval.episodes == 0 {
            bail!("eval.episodes must be at least 1");
        }
        Ok(())
    }

    pub fn run_dir(&self) -> PathBuf {
        self.run.dir.clone().unwrap_or_else(|| PathBuf::from("runs").join(&self.run.name))
    }

    /// PPO iterations the budget allows (at least one).
    pub fn num_iterations(&self) -> u64 {
        self.run.total_steps.div_ceil(self.rollout.batch_steps).max(1)
    }
}

/// Sets `a.b.c=value` in a TOML document, creating tables on the way.
fn apply_set(doc: &mut toml::Table, set: &str) -> Result<()> {
    let (key, raw) = set.split_once('=').context("expected KEY=VALUE")?;
    let parts: Vec<&str> = key.trim().split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        bail!("empty key segment in {key:?}");
    }
    // Parsed as the right-hand side of a TOML assignment; a bare word is taken as a string.
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").context("no value")?,
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    set_key(doc, key.trim(), value)
}

/// Sets `key` (dotted: `table.field`) in `doc`, making the tables on the way.
fn set_key(doc: &mut toml::Table, key: &str, value: toml::Value) -> Result<()> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut table = doc;
    for p in &parts[..parts.len() - 1] {
        table = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .with_context(|| format!("{p} is not a table"))?;
    }
    table.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// `[snapshots]`: a grid of `points[j]` values from `low[j]` to `high[j]` per observation
/// dimension (raw units, as the env reports them).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SnapshotConfig {
    /// 0: no snapshots.
    pub every_iterations: u64,
    pub low: Vec<f32>,
    pub high: Vec<f32>,
    pub points: Vec<usize>,
}

/// Most grid states a snapshot may hold (each line of snapshots.jsonl carries all of them).
pub const MAX_STATES: usize = 20_000;

impl SnapshotConfig {
    /// Checks what does not need the env's spaces.
    pub fn validate(&self) -> Result<()> {
        if self.every_iterations == 0 {
            return Ok(());
        }
        let d = self.points.len();
        if d == 0 || self.low.len() != d || self.high.len() != d {
            bail!(
                "snapshots.low, .high and .points must list one value per observation dimension (got {}, {}, {})",
                self.low.len(),
                self.high.len(),
                d
            );
        }
        if self.points.contains(&0) || self.low.iter().chain(&self.high).any(|x| !x.is_finite()) {
            bail!("snapshots.points must be at least 1 and snapshots.low/high finite");
        }
        let total = self.points.iter().try_fold(1usize, |p, &x| p.checked_mul(x)).unwrap_or(usize::MAX);
        if total > MAX_STATES {
            bail!("snapshots grid has {total} states, more than {MAX_STATES}");
        }
        Ok(())
    }
}

/// `[visits]`: a histogram of the raw observation dimensions `dims` over the box `low`..`high`
/// in `bins` cells, with the mean intrinsic reward, D and πe's share per cell, one line of
/// `visits.jsonl` per window of `every_iterations` iterations (rl/visits.rs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisitsConfig {
    /// 0: off.
    pub every_iterations: u64,
    pub dims: [usize; 2],
    pub low: [f32; 2],
    pub high: [f32; 2],
    pub bins: [usize; 2],
}

impl Default for VisitsConfig {
    fn default() -> Self {
        VisitsConfig { every_iterations: 0, dims: [0, 1], low: [-1.0; 2], high: [1.0; 2], bins: [32; 2] }
    }
}

impl VisitsConfig {
    /// Checks against the observation size the run's spaces give.
    pub fn validate(&self, obs_dim: usize) -> Result<()> {
        if self.every_iterations == 0 {
            return Ok(());
        }
        if self.dims.iter().any(|&d| d >= obs_dim) || self.dims[0] == self.dims[1] {
            bail!("visits.dims {:?} must be two different observation dimensions below {obs_dim}", self.dims);
        }
        let box_ok = (0..2).all(|j| self.low[j].is_finite() && self.high[j].is_finite() && self.low[j] < self.high[j]);
        if !box_ok || self.bins.iter().any(|&b| !(1..=256).contains(&b)) {
            bail!("visits.low must lie below visits.high (finite) and visits.bins in 1..=256");
        }
        Ok(())
    }
}

/// How the learner's session joins the network.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct TransportConfig {
    /// `router` (default: one machine needs no other service), `peer`, or `client` (connect to a
    /// zenohd router or mesh, see deploy/).
    #[serde(default = "default_mode")]
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    #[serde(default = "default_listen")]
    pub listen: Vec<String>,
    /// Endpoints to connect to (routers), e.g. `tcp/10.0.0.5:7447`.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 config file (TLS, ACL, ...), applied first; the fields above override it.
    #[serde(default)]
    pub zenoh_config: Option<PathBuf>,
}

fn default_mode() -> String {
    "router".into()
}
fn default_listen() -> Vec<String> {
    vec!["tcp/127.0.0.1:7447".into()]
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig { mode: default_mode(), listen: default_listen(), connect: vec![], zenoh_config: None }
    }
}

#[cfg(test)]
mod tests;
