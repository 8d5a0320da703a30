//! Message types. Field order is wire order: never reorder without bumping
//! [`crate::PROTOCOL_VERSION`] and the Python mirror.
//!
//! Arrays are flat, time-major struct-of-arrays: `(T, K, ...)` row-major, so a receiver can view
//! them with `numpy.frombuffer(...).reshape(T, K, ...)` without copying.

use serde::{Deserialize, Serialize};

/// Sent once by an actor when it starts: who it is and the spaces of its environments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    pub actor_id: String,
    /// Gymnasium id, e.g. `Hopper-v5`.
    pub env_id: String,
    /// K, the number of environments this actor steps in lock-step.
    pub num_envs: u32,
    /// Flattened observation size.
    pub obs_dim: u32,
    pub act_dim: u32,
    /// Action-space bounds (finite, `low <= high`), `act_dim` each.
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
    /// Seed the actor derived its environments' and sampler's seeds from.
    pub seed: u64,
    pub host: String,
    pub pid: u32,
    /// Free-form software description, e.g. `valex 0.1.0; gymnasium 1.4.0`.
    pub software: String,
}

/// T steps of K environments, produced by one policy version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    pub actor_id: String,
    /// Version of the weights that chose every action in this chunk.
    pub policy_version: u64,
    /// Per-actor sequence number, starting at 0; lets the learner see loss and duplicates.
    pub chunk_seq: u64,
    pub t: u32,
    pub k: u32,
    pub obs_dim: u32,
    pub act_dim: u32,
    /// `(T+1, K, obs_dim)` raw observations; row t+1 follows row t except where step t ended an
    /// episode, where it is the first observation of the next episode.
    pub obs: Vec<f32>,
    /// `(T, K, act_dim)` actions as sampled, before clipping to the action bounds.
    pub actions: Vec<f32>,
    /// `(T, K)` log-density of the action under the policy that was selected.
    pub behavior_logp: Vec<f32>,
    /// `(T, K)` which policy acted: 0 = exploitation πi, 1 = exploration πe.
    pub selected: Vec<u8>,
    /// `(T, K)` the selector's D = KL(πi ‖ πe) at the step's state (0 for M1).
    pub kl: Vec<f32>,
    /// `(T, K)` environment rewards.
    pub rewards: Vec<f32>,
    /// `(T, K)` 1 where the step terminated the episode.
    pub terminated: Vec<u8>,
    /// `(T, K)` 1 where the step truncated the episode (time limit).
    pub truncated: Vec<u8>,
    /// `(n_done, obs_dim)`: the true next observation of each step that ended an episode, in
    /// `(t, k)` row-major order of those steps.
    pub final_obs: Vec<f32>,
}

/// Which of the paper's methods a run trains. Text formats (TOML, JSON) accept `m2` as well as
/// `M2`, the spelling of the learner's `--method`; the wire carries the variant index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Method {
    /// PPO on πi alone.
    #[serde(alias = "m1")]
    M1,
    /// M1 + Policy Selector + πe on the ICM reward.
    #[serde(alias = "m2")]
    M2,
    /// M2 + GAIL reward for πi.
    #[serde(alias = "m3")]
    M3,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    Identity,
    Tanh,
    Relu,
}

/// A dense layer `y = act(W x + b)`, `W` row-major `(out_dim, in_dim)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    pub in_dim: u32,
    pub out_dim: u32,
    pub activation: Activation,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// A diagonal Gaussian policy: mean from an MLP, state-independent `log_std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyParams {
    pub layers: Vec<Dense>,
    pub log_std: Vec<f32>,
}

/// The learner's observation normaliser: policies see `clip((obs - mean) / sqrt(var + eps), -clip, clip)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    pub eps: f32,
    pub clip: f32,
}

/// How actors produce rollouts for this version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutPlan {
    /// T, steps per environment in one chunk.
    pub steps_per_chunk: u32,
    /// Sync: send one chunk per version, then wait for the next. Async: never wait.
    pub sync: bool,
}

/// Everything an actor needs to act: published after every update and served to late joiners.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    pub version: u64,
    pub method: Method,
    /// Policy Selector threshold λ: exploit when KL(πi ‖ πe) > λ.
    pub lambda: f32,
    pub obs_dim: u32,
    pub act_dim: u32,
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
    pub obs_norm: ObsNorm,
    pub plan: RolloutPlan,
    /// πi.
    pub exploit: PolicyParams,
    /// πe; `None` for M1.
    pub explore: Option<PolicyParams>,
}

/// One finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    pub actor_id: String,
    pub policy_version: u64,
    pub env_index: u32,
    pub episode_return: f64,
    pub length: u32,
    /// `info["is_success"]` at the end, where the environment reports it.
    pub success: Option<bool>,
    /// Share of the episode's steps on which the selector chose πi.
    pub exploit_share: f32,
    /// The evaluation request this episode answers (deterministic mean action); `None` in training.
    pub eval_request: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Finish the current chunk, close environments, exit.
    Stop,
    /// Run `episodes` episodes with πi's mean action under weights `policy_version` (or newer)
    /// and report each as [`EpisodeStats`] with `eval_request = Some(request_id)`.
    Evaluate { request_id: u64, episodes: u32, policy_version: u64 },
    /// The learner refused this actor's Hello (spaces or environment do not match the run); the
    /// actor prints the reason and exits.
    Reject { reason: String },
}

/// An order from the learner to one actor (`target = Some(id)`) or to all.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Control {
    pub target: Option<String>,
    pub command: Command,
}
