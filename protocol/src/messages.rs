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
    /// Which part of the flat observation each leaf of a Dict / Tuple observation space fills,
    /// in Gymnasium's flatten order: `key:shape` entries joined by `,` (e.g.
    /// `achieved_goal:2,desired_goal:2,observation:4`; see [`crate::layout`]). Empty for a Box.
    pub obs_layout: String,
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
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Method {
    /// PPO on πi alone.
    #[serde(alias = "m1")]
    #[cfg_attr(feature = "clap", value(alias = "M1"))]
    M1,
    /// M1 + Policy Selector + πe on the ICM reward.
    #[serde(alias = "m2")]
    #[cfg_attr(feature = "clap", value(alias = "M2"))]
    M2,
    /// M2 + GAIL reward for πi.
    #[serde(alias = "m3")]
    #[cfg_attr(feature = "clap", value(alias = "M3"))]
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
    /// Steps a selector choice holds once made: 1 decides at every step (the paper's rule), N
    /// once per N steps of an episode, 0 once per episode. A choice also ends with its episode.
    pub segment: u32,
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
    /// The learner is collecting `policy_version` and holds no chunk of this actor's for it,
    /// though the actor is live: its link dropped (a liveliness flap) or its last chunk was stale,
    /// so a chunk or a weights publication may have been lost on the way. The actor fetches
    /// weights of at least that version if it has older ones and, in sync mode, collects a chunk
    /// for it again instead of waiting for newer weights that will never come.
    Resync { policy_version: u64 },
}

/// An order from the learner to one actor (`target = Some(id)`) or to all.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Control {
    pub target: Option<String>,
    pub command: Command,
}

// ----------------------------------------------------------------------------- environment server
// Gymnasium semantics over queries on `valex/<run>/env/<name>/{spec,reset,step,close}`: the
// request goes in the query payload, the reply (or an `EnvReply::Error`) comes back as its answer.
// The fast path (`Act` / `Acted`) is a publication each way instead, on the session's own keys
// `valex/<run>/env/<name>/client/<client>/act/<session>` and `…/obs/<session>` (`keys::env_session`).

/// Element type of a Box space. Values travel as f64, which holds every f32, u8 and i32 exactly
/// (and i64 up to 2^53), so a client rebuilds the server's arrays bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Dtype {
    Float32,
    Float64,
    Uint8,
    Int32,
    Int64,
}

/// A Gymnasium space: the two kinds the server serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Space {
    /// `low` and `high` hold one value per element (row-major over `shape`); ±∞ allowed, NaN not.
    Box { shape: Vec<u32>, dtype: Dtype, low: Vec<f64>, high: Vec<f64> },
    /// The integers `start .. start + n`.
    Discrete { n: u64, start: i64 },
}

impl Space {
    /// Values one element of this space takes on the wire (a Discrete value is one number).
    pub fn flat_size(&self) -> u64 {
        match self {
            Space::Box { shape, .. } => shape.iter().fold(1u64, |n, &d| n.saturating_mul(d as u64)),
            Space::Discrete { .. } => 1,
        }
    }
}

/// What a client opening a session learns: its session id and the spaces of its K envs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    pub session: u64,
    /// Gymnasium id the server made, e.g. `Hopper-v5`.
    pub env_id: String,
    /// K, the envs in this session, stepped together.
    pub num_envs: u32,
    pub observation_space: Space,
    pub action_space: Space,
    /// The env's time limit, where its registration has one.
    pub max_episode_steps: Option<u32>,
    /// Who serves it, for error messages: `<name> on <host> (pid <pid>)`.
    pub server: String,
    /// Where each leaf of the env's Dict / Tuple observation lies in the flat Box the server
    /// serves (the format of Hello's `obs_layout`, [`crate::layout`]); empty when it is a Box.
    pub obs_layout: String,
}

/// A client's request; each goes to the key of its kind (`Open` to `spec`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum EnvRequest {
    /// Open a session of `num_envs` envs (0: the server's default).
    Open {
        client: String,
        num_envs: u32,
    },
    /// Reset the envs where `mask` is 1 (every env when `mask` is empty); env i gets `seed + i`.
    /// `options` is Gymnasium's `options` dict as JSON, or empty for none.
    Reset {
        session: u64,
        seed: Option<u64>,
        mask: Vec<u8>,
        options: String,
    },
    /// `(K, action flat size)` actions, one row per env.
    Step {
        session: u64,
        actions: Vec<f64>,
    },
    Close {
        session: u64,
    },
    /// The fast path's step, published on the session's `act` key; answered by
    /// [`EnvReply::Acted`] (or an `Error`) on its `obs` key.
    Act {
        session: u64,
        /// Echoed by the reply: a client tells its answer from a late one.
        seq: u64,
        /// Envs (1) reset, unseeded, instead of stepped, their action rows ignored: gymnasium's
        /// next-step autoreset. Empty: step every env.
        reset: Vec<u8>,
        /// Reset every env that ends in this step at once, its final observation in the reply's
        /// `final_obs`: Stable-Baselines3's same-step autoreset.
        autoreset: bool,
        /// `(K, action flat size)`.
        actions: Vec<f64>,
    },
}

/// Why the server refused a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum EnvErrorCode {
    /// Undecodable, the wrong request for the key, or a wrong shape, dtype or value.
    BadRequest,
    /// Over the server's payload limit.
    TooLarge,
    /// No such session: never opened, closed, or timed out.
    UnknownSession,
    /// A step on an env whose episode ended (or never started) without a reset.
    NotReset,
    /// The server has as many sessions as it allows.
    SessionLimit,
    /// The environment itself raised or returned non-finite values.
    EnvFailure,
}

/// The server's answer to an [`EnvRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum EnvReply {
    Spec(EnvSpec),
    /// `(K, obs flat size)` observations (of every env, reset or not) and each env's info dict
    /// as JSON (`{}` for envs not reset); only JSON-representable scalar entries are kept.
    Reset {
        num_envs: u32,
        obs_size: u32,
        obs: Vec<f64>,
        infos: Vec<String>,
    },
    /// `(K, obs flat size)` observations after the step, `(K,)` rewards and flags, infos as JSON.
    /// No autoreset: an env that ended returns its final observation and waits for a reset.
    Step {
        num_envs: u32,
        obs_size: u32,
        obs: Vec<f64>,
        rewards: Vec<f64>,
        terminated: Vec<u8>,
        truncated: Vec<u8>,
        infos: Vec<String>,
    },
    Closed,
    Error {
        code: EnvErrorCode,
        message: String,
    },
    /// The answer to [`EnvRequest::Act`]: as `Step`, with `obs` after any reset. An env reset
    /// instead of stepped reports reward 0, both flags 0 and its reset info.
    Acted {
        seq: u64,
        num_envs: u32,
        obs_size: u32,
        obs: Vec<f64>,
        rewards: Vec<f64>,
        terminated: Vec<u8>,
        truncated: Vec<u8>,
        infos: Vec<String>,
        /// With `autoreset`: the final observations of the envs that ended, in env order; else empty.
        final_obs: Vec<f64>,
    },
}
