//! Post-decode checks: every length against its shape fields, every float finite, every flag 0/1.

use crate::{
    codec::Kind, Command, Control, Dense, EnvReply, EnvRequest, EnvSpec, EpisodeStats, Hello, Message, ObsNorm,
    PolicyParams, ProtocolError, Rollout, Space, Weights,
};

/// Multiplies shape fields without overflow; a product that overflows cannot match any length.
fn product(field: &'static str, dims: &[u32]) -> Result<u64, ProtocolError> {
    dims.iter()
        .try_fold(1u64, |acc, &d| acc.checked_mul(d as u64))
        .ok_or_else(|| ProtocolError::Invalid { field, reason: format!("shape {dims:?} overflows") })
}

fn len_is<T>(field: &'static str, v: &[T], expected: u64) -> Result<(), ProtocolError> {
    if v.len() as u64 != expected {
        return Err(ProtocolError::Shape { field, expected, found: v.len() as u64 });
    }
    Ok(())
}

fn finite(field: &'static str, v: &[f32]) -> Result<(), ProtocolError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(ProtocolError::NonFinite { field, index }),
        None => Ok(()),
    }
}

fn finite64(field: &'static str, v: &[f64]) -> Result<(), ProtocolError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(ProtocolError::NonFinite { field, index }),
        None => Ok(()),
    }
}

fn finite_scalar(field: &'static str, x: f64) -> Result<(), ProtocolError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(ProtocolError::NonFinite { field, index: 0 })
    }
}

fn flags(field: &'static str, v: &[u8]) -> Result<(), ProtocolError> {
    match v.iter().position(|&x| x > 1) {
        Some(i) => Err(ProtocolError::Invalid { field, reason: format!("element {i} is {}, not 0 or 1", v[i]) }),
        None => Ok(()),
    }
}

fn positive(field: &'static str, x: u32) -> Result<(), ProtocolError> {
    if x == 0 {
        return Err(ProtocolError::Invalid { field, reason: "must be at least 1".into() });
    }
    Ok(())
}

fn bounds(act_dim: u32, low: &[f32], high: &[f32]) -> Result<(), ProtocolError> {
    len_is("act_low", low, act_dim as u64)?;
    len_is("act_high", high, act_dim as u64)?;
    finite("act_low", low)?;
    finite("act_high", high)?;
    if let Some(i) = low.iter().zip(high).position(|(l, h)| l > h) {
        return Err(ProtocolError::Invalid {
            field: "act_low",
            reason: format!("act_low[{i}] = {} exceeds act_high[{i}] = {}", low[i], high[i]),
        });
    }
    Ok(())
}

impl Message for Hello {
    const KIND: Kind = Kind::Hello;
    fn validate(&self) -> Result<(), ProtocolError> {
        positive("num_envs", self.num_envs)?;
        positive("obs_dim", self.obs_dim)?;
        obs_layout(&self.obs_layout, self.obs_dim)?;
        positive("act_dim", self.act_dim)?;
        bounds(self.act_dim, &self.act_low, &self.act_high)
    }
}

/// Longest Hello `obs_layout` in bytes: a Dict of thousands of leaves fits, and a peer cannot
/// make the learner parse (and keep, in every checkpoint) megabytes of it.
pub const MAX_LAYOUT_LEN: usize = 1 << 16;

/// A layout is well formed (`crate::layout`), bounded, and fills exactly the `obs_dim` values it
/// describes; the empty one (a Box) fits any `obs_dim`.
fn obs_layout(layout: &str, obs_dim: u32) -> Result<(), ProtocolError> {
    let field = "obs_layout";
    if layout.len() > MAX_LAYOUT_LEN {
        return Err(ProtocolError::Invalid {
            field,
            reason: format!("{} bytes exceed {MAX_LAYOUT_LEN}", layout.len()),
        });
    }
    match crate::layout::size(layout) {
        Err(reason) => Err(ProtocolError::Invalid { field, reason }),
        Ok(Some(n)) if n != obs_dim as u64 => {
            Err(ProtocolError::Invalid { field, reason: format!("its leaves fill {n} values, obs_dim is {obs_dim}") })
        }
        Ok(_) => Ok(()),
    }
}

impl Message for Rollout {
    const KIND: Kind = Kind::Rollout;
    fn validate(&self) -> Result<(), ProtocolError> {
        positive("t", self.t)?;
        positive("k", self.k)?;
        positive("obs_dim", self.obs_dim)?;
        positive("act_dim", self.act_dim)?;
        let steps = product("t", &[self.t, self.k])?;
        let rows = (self.t as u64 + 1) * self.k as u64;
        len_is("obs", &self.obs, rows.saturating_mul(self.obs_dim as u64))?;
        len_is("actions", &self.actions, product("actions", &[self.t, self.k, self.act_dim])?)?;
        len_is("behavior_logp", &self.behavior_logp, steps)?;
        len_is("selected", &self.selected, steps)?;
        len_is("kl", &self.kl, steps)?;
        len_is("rewards", &self.rewards, steps)?;
        len_is("terminated", &self.terminated, steps)?;
        len_is("truncated", &self.truncated, steps)?;
        flags("selected", &self.selected)?;
        flags("terminated", &self.terminated)?;
        flags("truncated", &self.truncated)?;
        let done = self.terminated.iter().zip(&self.truncated).filter(|(a, b)| **a | **b != 0).count();
        len_is("final_obs", &self.final_obs, done as u64 * self.obs_dim as u64)?;
        finite("obs", &self.obs)?;
        finite("actions", &self.actions)?;
        finite("behavior_logp", &self.behavior_logp)?;
        finite("kl", &self.kl)?;
        finite("rewards", &self.rewards)?;
        finite("final_obs", &self.final_obs)
    }
}

impl Rollout {
    /// Number of steps that ended an episode (rows of `final_obs`).
    pub fn num_done(&self) -> usize {
        self.terminated.iter().zip(&self.truncated).filter(|(a, b)| **a | **b != 0).count()
    }
}

fn dense(d: &Dense) -> Result<(), ProtocolError> {
    positive("layers.in_dim", d.in_dim)?;
    positive("layers.out_dim", d.out_dim)?;
    len_is("layers.weight", &d.weight, product("layers.weight", &[d.out_dim, d.in_dim])?)?;
    len_is("layers.bias", &d.bias, d.out_dim as u64)?;
    finite("layers.weight", &d.weight)?;
    finite("layers.bias", &d.bias)
}

fn policy(field: &'static str, p: &PolicyParams, obs_dim: u32, act_dim: u32) -> Result<(), ProtocolError> {
    if p.layers.is_empty() {
        return Err(ProtocolError::Invalid { field, reason: "no layers".into() });
    }
    let mut width = obs_dim;
    for (i, d) in p.layers.iter().enumerate() {
        dense(d)?;
        if d.in_dim != width {
            return Err(ProtocolError::Invalid {
                field,
                reason: format!("layer {i} takes {} inputs but receives {width}", d.in_dim),
            });
        }
        width = d.out_dim;
    }
    if width != act_dim {
        return Err(ProtocolError::Invalid { field, reason: format!("outputs {width} values, act_dim is {act_dim}") });
    }
    len_is("log_std", &p.log_std, act_dim as u64)?;
    finite("log_std", &p.log_std)
}

fn obs_norm(n: &ObsNorm, obs_dim: u32) -> Result<(), ProtocolError> {
    len_is("obs_norm.mean", &n.mean, obs_dim as u64)?;
    len_is("obs_norm.var", &n.var, obs_dim as u64)?;
    finite("obs_norm.mean", &n.mean)?;
    finite("obs_norm.var", &n.var)?;
    if let Some(i) = n.var.iter().position(|v| *v < 0.0) {
        return Err(ProtocolError::Invalid { field: "obs_norm.var", reason: format!("element {i} is negative") });
    }
    if !(n.eps.is_finite() && n.eps > 0.0) {
        return Err(ProtocolError::Invalid {
            field: "obs_norm.eps",
            reason: format!("{} is not a positive number", n.eps),
        });
    }
    if !(n.clip.is_finite() && n.clip > 0.0) {
        return Err(ProtocolError::Invalid {
            field: "obs_norm.clip",
            reason: format!("{} is not a positive number", n.clip),
        });
    }
    Ok(())
}

impl Message for Weights {
    const KIND: Kind = Kind::Weights;
    fn validate(&self) -> Result<(), ProtocolError> {
        positive("obs_dim", self.obs_dim)?;
        positive("act_dim", self.act_dim)?;
        finite_scalar("lambda", self.lambda as f64)?;
        bounds(self.act_dim, &self.act_low, &self.act_high)?;
        obs_norm(&self.obs_norm, self.obs_dim)?;
        positive("plan.steps_per_chunk", self.plan.steps_per_chunk)?;
        policy("exploit", &self.exploit, self.obs_dim, self.act_dim)?;
        match (&self.explore, self.method) {
            (Some(p), _) => policy("explore", p, self.obs_dim, self.act_dim),
            (None, crate::Method::M1) => Ok(()),
            (None, m) => {
                Err(ProtocolError::Invalid { field: "explore", reason: format!("{m:?} needs an exploration policy") })
            }
        }
    }
}

impl Message for EpisodeStats {
    const KIND: Kind = Kind::EpisodeStats;
    fn validate(&self) -> Result<(), ProtocolError> {
        finite_scalar("episode_return", self.episode_return)?;
        finite_scalar("exploit_share", self.exploit_share as f64)?;
        if !(0.0..=1.0).contains(&self.exploit_share) {
            return Err(ProtocolError::Invalid {
                field: "exploit_share",
                reason: format!("{} is outside [0, 1]", self.exploit_share),
            });
        }
        Ok(())
    }
}

impl Message for Control {
    const KIND: Kind = Kind::Control;
    fn validate(&self) -> Result<(), ProtocolError> {
        match self.command {
            Command::Stop | Command::Reject { .. } | Command::Resync { .. } => Ok(()),
            Command::Evaluate { episodes, .. } => positive("episodes", episodes),
        }
    }
}

/// Largest flat size of one space element: far above any env valex serves (an 84×84×4 Atari
/// stack is 28k), low enough that `K × size` never overflows and a spec never asks for gigabytes.
pub const MAX_SPACE_SIZE: u64 = 1 << 24;

fn space(field: &'static str, s: &Space) -> Result<(), ProtocolError> {
    match s {
        Space::Box { shape, low, high, .. } => {
            if let Some(i) = shape.iter().position(|&d| d == 0) {
                return Err(ProtocolError::Invalid { field, reason: format!("Box dimension {i} is 0") });
            }
            let size = product(field, shape)?;
            if size > MAX_SPACE_SIZE {
                return Err(ProtocolError::Invalid {
                    field,
                    reason: format!("Box of {size} elements exceeds {MAX_SPACE_SIZE}"),
                });
            }
            len_is("space.low", low, size)?;
            len_is("space.high", high, size)?;
            // ±∞ bounds are ordinary (MuJoCo observations); NaN is not a bound.
            for (name, v) in [("space.low", low), ("space.high", high)] {
                if let Some(index) = v.iter().position(|x| x.is_nan()) {
                    return Err(ProtocolError::NonFinite { field: name, index });
                }
            }
            if let Some(i) = low.iter().zip(high).position(|(l, h)| l > h) {
                return Err(ProtocolError::Invalid {
                    field,
                    reason: format!("low[{i}] = {} exceeds high[{i}] = {}", low[i], high[i]),
                });
            }
            Ok(())
        }
        Space::Discrete { n, .. } => {
            if *n == 0 {
                return Err(ProtocolError::Invalid { field, reason: "Discrete space of 0 values".into() });
            }
            Ok(())
        }
    }
}

fn env_spec(s: &EnvSpec) -> Result<(), ProtocolError> {
    positive("num_envs", s.num_envs)?;
    space("observation_space", &s.observation_space)?;
    space("action_space", &s.action_space)?;
    // `space` bounded the flat size by MAX_SPACE_SIZE, far below u32::MAX.
    obs_layout(&s.obs_layout, s.observation_space.flat_size() as u32)
}

impl Message for EnvRequest {
    const KIND: Kind = Kind::EnvRequest;
    fn validate(&self) -> Result<(), ProtocolError> {
        match self {
            EnvRequest::Open { .. } | EnvRequest::Close { .. } => Ok(()),
            EnvRequest::Reset { mask, .. } => flags("mask", mask),
            EnvRequest::Step { actions, .. } => finite64("actions", actions),
            EnvRequest::Act { reset, actions, .. } => {
                flags("reset", reset)?;
                finite64("actions", actions)
            }
        }
    }
}

/// `(num_envs, obs_size)` observations and one info per env, the part both replies share.
fn observed(num_envs: u32, obs_size: u32, obs: &[f64], infos: &[String]) -> Result<(), ProtocolError> {
    positive("num_envs", num_envs)?;
    len_is("obs", obs, num_envs as u64 * obs_size as u64)?;
    len_is("infos", infos, num_envs as u64)?;
    finite64("obs", obs)
}

/// A step's outcome, shared by `Step` and `Acted`.
fn stepped(
    num_envs: u32,
    obs_size: u32,
    obs: &[f64],
    rewards: &[f64],
    terminated: &[u8],
    truncated: &[u8],
    infos: &[String],
) -> Result<(), ProtocolError> {
    observed(num_envs, obs_size, obs, infos)?;
    let k = num_envs as u64;
    len_is("rewards", rewards, k)?;
    len_is("terminated", terminated, k)?;
    len_is("truncated", truncated, k)?;
    flags("terminated", terminated)?;
    flags("truncated", truncated)?;
    finite64("rewards", rewards)
}

impl Message for EnvReply {
    const KIND: Kind = Kind::EnvReply;
    fn validate(&self) -> Result<(), ProtocolError> {
        match self {
            EnvReply::Spec(s) => env_spec(s),
            EnvReply::Reset { num_envs, obs_size, obs, infos } => observed(*num_envs, *obs_size, obs, infos),
            EnvReply::Step { num_envs, obs_size, obs, rewards, terminated, truncated, infos } => {
                stepped(*num_envs, *obs_size, obs, rewards, terminated, truncated, infos)
            }
            EnvReply::Acted { num_envs, obs_size, obs, rewards, terminated, truncated, infos, final_obs, .. } => {
                stepped(*num_envs, *obs_size, obs, rewards, terminated, truncated, infos)?;
                // Zero rows, or one per env that ended (obs_size 0 would make any length a multiple).
                let ended = terminated.iter().zip(truncated).filter(|(a, b)| **a == 1 || **b == 1).count() as u64;
                let rows = if *obs_size == 0 { 0 } else { final_obs.len() as u64 / *obs_size as u64 };
                if final_obs.len() as u64 != rows * *obs_size as u64 || (rows != 0 && rows != ended) {
                    return Err(ProtocolError::Invalid {
                        field: "final_obs",
                        reason: format!(
                            "{} values are neither empty nor one row of {obs_size} per ended env ({ended})",
                            final_obs.len()
                        ),
                    });
                }
                finite64("final_obs", final_obs)
            }
            EnvReply::Closed | EnvReply::Error { .. } => Ok(()),
        }
    }
}
