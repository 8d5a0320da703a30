//! What one update reports, and the names its figures carry in metrics.jsonl and TensorBoard.

use serde::Serialize;

use crate::method::gail::GailStats;
use crate::method::icm::IcmStats;
use crate::method::ppo::PpoStats;
use crate::method::rnd::RndStats;
use crate::method::selector::SelectorStats;
use crate::method::sil::SilStats;

/// Figures of one policy's update.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct PolicyStats {
    /// `None` when the policy had no samples to learn from (`policy_data = "own"`).
    pub ppo: Option<PpoStats>,
    /// Mean closed-form KL(π_old ‖ π_new) over the states it trained on: how far the update
    /// moved the policy (the PPO ratio's approx KL is against the behaviour policy instead,
    /// which for steps the other policy chose measures the selection, not the update).
    pub kl_to_old: f64,
    pub std_mean: f64,
    pub samples: usize,
    /// Mean V-trace weight min(1, π/μ) over the batch (`selector.off_policy = "vtrace"`): 1 when
    /// every step is one the policy would take as likely as whoever took it.
    pub trace_mean: Option<f64>,
}

/// Figures of one update, for metrics.
#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdateStats {
    pub batch_steps: usize,
    pub policy_lag_mean: f64,
    pub learning_rate: f32,
    pub reward_raw_mean: f64,
    pub reward_scaled_mean: f64,
    pub exploit: PolicyStats,
    pub explore: Option<PolicyStats>,
    pub icm: Option<IcmStats>,
    pub rnd: Option<RndStats>,
    /// PPO + RND's second value head V_i: its value loss (`bonus.kind = "rnd"`).
    pub intrinsic_value_loss: Option<f64>,
    pub intrinsic_raw_mean: f64,
    pub intrinsic_scaled_mean: f64,
    pub icm_feature_rms: f64,
    pub gail: Option<GailStats>,
    pub gail_raw_mean: f64,
    pub gail_scaled_mean: f64,
    pub selector: SelectorStats,
    /// Share of version-v steps whose recorded choice differs from the learner's own.
    pub selector_mismatch: Option<f64>,
    /// The adapted λ the next weights ship (`selector.target_exploit_share`).
    pub lambda_next: Option<f64>,
    /// Explore when stuck (`selector.stuck_share`) and `[improving]`: the share the next λ aims
    /// at, and πi's own-step reward over the progress test's window.
    pub target_share: Option<f64>,
    pub own_reward: Option<f64>,
    /// Self-imitation of πi (`[sil]`).
    pub sil: Option<SilStats>,
    /// `[improving]`: whether its replacements are in force for the next update.
    pub improving: Option<bool>,
    /// Seconds per stage, in order.
    pub timings: Vec<(&'static str, f64)>,
}

impl UpdateStats {
    /// The selector's figures that only some configurations have: the adapted λ, the share the
    /// explore-when-stuck schedule aims at and its signal, and the per-step choices' check.
    fn selector_extras(&self) -> impl Iterator<Item = (String, f64)> {
        [
            ("lambda", self.lambda_next),
            ("target_share", self.target_share),
            ("own_reward", self.own_reward),
            ("mismatch", self.selector_mismatch),
        ]
        .into_iter()
        .filter_map(|(k, x)| Some((format!("selector/{k}"), x?)))
    }

    /// Named scalars for metrics.jsonl and TensorBoard (component prefixes as CleanRL's).
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let mut out: Vec<(String, f64)> = vec![
            ("charts/learning_rate".into(), self.learning_rate as f64),
            ("charts/policy_lag".into(), self.policy_lag_mean),
            ("charts/reward_raw_mean".into(), self.reward_raw_mean),
            ("charts/reward_scaled_mean".into(), self.reward_scaled_mean),
            ("selector/exploit_share".into(), self.selector.exploit_share),
        ];
        if let Some(on) = self.improving {
            out.push(("selector/improving".into(), on as u8 as f64));
        }
        self.policy_scalars(&mut out);
        self.curiosity_scalars(&mut out);
        if let Some(v) = self.intrinsic_value_loss {
            out.push(("exploit/intrinsic_value_loss".into(), v));
        }
        if self.explore.is_some() {
            let s = &self.selector;
            for (k, x) in [("kl_mean", s.kl_mean), ("kl_p10", s.kl_p10), ("kl_p50", s.kl_p50), ("kl_p90", s.kl_p90)] {
                out.push((format!("selector/{k}"), x));
            }
        }
        if let Some(g) = &self.gail {
            for (k, x) in [
                ("loss", g.loss),
                ("expert_accuracy", g.expert_accuracy),
                ("agent_accuracy", g.agent_accuracy),
                ("expert_d", g.expert_d),
                ("agent_d", g.agent_d),
                ("grad_norm", g.grad_norm),
                ("reward_raw_mean", self.gail_raw_mean),
                ("reward_scaled_mean", self.gail_scaled_mean),
            ] {
                out.push((format!("gail/{k}"), x));
            }
        }
        if let Some(s) = &self.sil {
            for (k, x) in [
                ("buffered", s.buffered as f64),
                ("evaluated", s.evaluated as f64),
                ("positive", s.positive),
                ("policy_loss", s.policy_loss),
                ("value_loss", s.value_loss),
                ("advantage", s.advantage),
                ("grad_norm", s.grad_norm),
            ] {
                out.push((format!("sil/{k}"), x));
            }
        }
        out.extend(self.selector_extras());
        out.extend(self.timings.iter().map(|(k, t)| (format!("time/update/{k}"), *t)));
        out
    }

    /// πi's and πe's: PPO's losses and diagnostics, σ, the KL to the policy before the update.
    fn policy_scalars(&self, out: &mut Vec<(String, f64)>) {
        for (name, p) in [("exploit", Some(&self.exploit)), ("explore", self.explore.as_ref())] {
            let Some(p) = p else { continue };
            out.push((format!("{name}/kl_to_old"), p.kl_to_old));
            out.push((format!("{name}/std"), p.std_mean));
            if let Some(rho) = p.trace_mean {
                out.push((format!("{name}/vtrace_rho"), rho));
            }
            out.push((format!("{name}/samples"), p.samples as f64));
            if let Some(s) = &p.ppo {
                for (k, x) in [
                    ("policy_loss", s.policy_loss),
                    ("value_loss", s.value_loss),
                    ("entropy", s.entropy),
                    ("approx_kl", s.approx_kl),
                    ("clipfrac", s.clip_frac),
                    ("explained_variance", s.explained_variance),
                    ("grad_norm", s.grad_norm),
                ] {
                    out.push((format!("{name}/{k}"), x));
                }
            }
        }
    }

    /// The intrinsic reward's model, ICM or RND, and its reward before and after scaling.
    fn curiosity_scalars(&self, out: &mut Vec<(String, f64)>) {
        if let Some(i) = &self.icm {
            out.push(("icm/forward_loss".into(), i.forward_loss));
            out.push(("icm/inverse_loss".into(), i.inverse_loss));
            out.push(("icm/grad_norm".into(), i.grad_norm));
            out.push(("icm/feature_rms".into(), self.icm_feature_rms));
            out.push(("icm/reward_raw_mean".into(), self.intrinsic_raw_mean));
            out.push(("icm/reward_scaled_mean".into(), self.intrinsic_scaled_mean));
        }
        if let Some(r) = &self.rnd {
            for (k, x) in [
                ("loss", r.loss),
                ("grad_norm", r.grad_norm),
                ("trained_share", r.trained_share),
                ("reward_raw_mean", self.intrinsic_raw_mean),
                ("reward_scaled_mean", self.intrinsic_scaled_mean),
            ] {
                out.push((format!("rnd/{k}"), x));
            }
        }
    }
}
