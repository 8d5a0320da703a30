//! The method (paper's M1, M2, M3): from an assembled batch to updated policies, and from
//! policies to the Weights actors act with (docs/design.md §2).
//!
//! One iteration, for the batch collected under version v, in named stages, each timed
//! (`time/update/<stage>`):
//! 1. `normalise`: s and s' with the observation statistics shipped in v (so the first epoch's
//!    ratio is exactly 1 for on-policy data);
//! 2. `gail` (M3): train the discriminator on the batch against as many demonstration pairs,
//!    then r_gail from the trained model (−log(1 − D), or its logit: `gail.reward`);
//! 3. `rewards`: r_x = w_env · r_env (+ w_gail · r_gail for M3), each stream scaled by its own
//!    per-actor return scaler before the weighted sum;
//! 4. `selector` (M2, M3): D and the choices the actors recorded, checked against the learner's
//!    own D on chunks of version v;
//! 5. `exploit` (M1) or `policies` (M2, M3): Vi, GAE, PPO on πi from r_x, then self-imitation
//!    (`sil`, when on); beside it on a second thread (M2, M3) the ICM trained on (s, a, s')
//!    (`icm`), r_i = η/2‖φ̂(s') − φ(s')‖² from the trained model, scaled by its own return
//!    scaler, then Ve, GAE, PPO on πe from r_i. `policies` is the wall time of both threads;
//!    `icm` and `sil` are their time inside it;
//! 6. `obs_stats`: fold the batch's raw observations into the statistics shipped with v + 1;
//!    then the progress test reads πi's steps and `[improving]` puts the settings it chooses in
//!    force for the next update and weights (`algo/improving.rs`), and λ adapts to the share.
//!
//! The two threads touch disjoint state (πi, the extrinsic scalers and the SIL buffer; πe, the
//! ICM and the intrinsic scalers), each with its own random stream, so the numbers do not depend
//! on how they interleave.
//!
//! Both policies learn from every step with the behaviour log-prob in the PPO ratio
//! (`policy_data = "all"`), or each from the steps it chose (`"own"`, an ablation); GAE runs
//! over the whole trajectory, whoever acted, with each step weighted by min(1, π/μ) under
//! `off_policy = "vtrace"` (rl/gae.rs), and with `"vtrace_clip_old"` PPO's ratio taken against
//! the policy before its update instead of against the one that acted.

use std::time::Instant;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use valex_protocol::Method;

use crate::config::{Config, ExploreConfig, OffPolicy, PolicyData, PpoConfig, StuckSignal};
use crate::method::curiosity::Curiosity;
use crate::method::demos::Demos;
use crate::method::gail::{Gail, Pairs};
use crate::method::ppo::{ActorCritic, PpoLearner};
use crate::method::selector::{self, SelectorStats, EXPLOIT, EXPLORE};
use crate::method::sil::{Sil, SilStats};
use crate::method::{PolicyStats, UpdateStats};
use crate::nn::MlpWork;
use crate::rl::batch::Batch;
use crate::rl::normalize::ObsNormalizer;
use crate::rl::returns::{self, mean};

/// The run's spaces, fixed by the first accepted Hello (or a checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spaces {
    pub env_id: String,
    pub obs_dim: usize,
    /// Hello's `obs_layout`: where each leaf of a Dict / Tuple observation lies in the flat
    /// vector (`valex_protocol::layout`); empty for a Box, and in checkpoints from before it.
    #[serde(default)]
    pub obs_layout: String,
    pub act_dim: usize,
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
}

/// A component's own seed, drawn from the run seed (splitmix64 of the seed mixed with the
/// tag). πi keeps the run seed itself; πe and the ICM must not share it: two policies built
/// from one seed start identical, D = 0 ≤ λ everywhere and the selector would never exploit.
pub fn component_seed(run_seed: u64, tag: &str) -> u64 {
    let mut z = tag.bytes().fold(run_seed ^ 0x9e37_79b9_7f4a_7c15, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

pub struct Algo {
    pub(super) method: Method,
    pub(super) spaces: Spaces,
    pub(super) exploit: PpoLearner,
    /// πe: present for M2 and M3.
    pub(super) explore: Option<PpoLearner>,
    /// The intrinsic reward's model: πe's (M2, M3, `explore.intrinsic`) or πi's bonus (`[bonus]`).
    pub(super) curiosity: Option<Curiosity>,
    /// PPO + a curiosity bonus (`[bonus]`, M1 only).
    pub(super) bonus: Option<Bonus>,
    /// The discriminator and its demonstrations: present for M3.
    pub(super) gail: Option<Imitation>,
    /// Self-imitation of πi's best steps: present when `sil.weight` > 0.
    pub(super) sil: Option<Sil>,
    /// `[improving]`: the progress test and the settings it switches between.
    pub(super) improving: Option<Improving>,
    /// The observation statistics and the streams' return scalers.
    pub(super) norm: Normalisers,
    /// How πi's extrinsic reward is made from the env's and the discriminator's.
    pub(super) reward: RewardMix,
    /// λ and how long a choice holds, as the next weights ship them, and how λ adapts.
    pub(super) choices: Choices,
    pub(super) explore_cfg: ExploreConfig,
    pub(super) policy_data: PolicyData,
    /// GAE, or V-trace targets for both policies (`selector.off_policy`; GAE for M1).
    pub(super) off_policy: OffPolicy,
    /// r_i of the last update's steps, before scaling (for `[visits]`).
    pub(super) last_intrinsic: Option<Vec<f32>>,
}

/// M3's discriminator with the demonstrations it learns from.
pub struct Imitation {
    pub(super) gail: Gail,
    pub(super) demos: Demos,
    /// The demonstrations' actions as the discriminator sees every action: clipped, in [−1, 1].
    expert_actions: Vec<f32>,
}

/// What the policies learn from: normalised s and s', the actions in [−1, 1] (for the ICM) and
/// πi's scaled reward stream.
struct Streams<'a> {
    obs: &'a [f32],
    next_obs: &'a [f32],
    unit_actions: &'a [f32],
    extrinsic: &'a [f32],
}

/// Times the stages of one update.
struct Stages(Vec<(&'static str, f64)>, Instant);

impl Stages {
    /// The time since the previous stage ended.
    fn done(&mut self, name: &'static str) {
        let now = Instant::now();
        self.0.push((name, now.duration_since(self.1).as_secs_f64()));
        self.1 = now;
    }

    /// A part timed on its own thread, inside the stage just done.
    fn record(&mut self, name: &'static str, secs: f64) {
        self.0.push((name, secs));
    }
}

impl Algo {
    pub fn new(cfg: &Config, spaces: Spaces) -> Result<Algo> {
        let (d, a, seed) = (spaces.obs_dim, spaces.act_dim, cfg.run.seed);
        let exploit = PpoLearner::new(d, a, cfg.ppo.clone(), seed).context("building πi")?;
        let (explore, intrinsic) = if cfg.run.method == Method::M1 {
            (None, cfg.bonus.intrinsic())
        } else {
            let epochs = cfg.explore.update_epochs.unwrap_or(cfg.ppo.update_epochs);
            let pe_cfg = PpoConfig { update_epochs: epochs, ..cfg.ppo.clone() };
            let pe = PpoLearner::new(d, a, pe_cfg, component_seed(seed, "explore")).context("building πe")?;
            (Some(pe), Some(cfg.explore.intrinsic))
        };
        // One seed tag whichever model it is: M2's ICM keeps the stream it always had.
        let curiosity =
            intrinsic.map(|kind| Curiosity::new(kind, cfg, d, a, component_seed(seed, "icm"))).transpose()?;
        let bonus = Bonus::new(&cfg.bonus, &cfg.ppo, d, component_seed(seed, "intrinsic_value"))?;
        let gail = if cfg.run.method == Method::M3 {
            let path = cfg.gail.demos.as_deref().context("method M3 needs gail.demos")?;
            let demos = Demos::load(path, Some(&spaces.env_id))?;
            demos.check_dims(d, a)?;
            let gail = Gail::new(d, a, cfg.gail.clone(), component_seed(seed, "gail"))
                .context("building the discriminator")?;
            let expert_actions = unit_actions(&demos.actions, &spaces);
            Some(Imitation { gail, demos, expert_actions })
        } else {
            None
        };
        let improving = Improving::new(cfg);
        // Built when either setting of `[improving]` imitates: its buffer outlives the switches.
        let imitates = cfg.sil.enabled() || cfg.improving.sil_weight.is_some_and(|w| w > 0.0);
        let sil = imitates.then(|| Sil::new(&cfg.sil, d, a, component_seed(seed, "sil")));
        let mut algo = Algo {
            method: cfg.run.method,
            norm: Normalisers::new(d),
            reward: RewardMix::new(cfg),
            spaces,
            exploit,
            explore,
            curiosity,
            bonus,
            gail,
            sil,
            improving,
            choices: Choices::new(cfg),
            explore_cfg: cfg.explore.clone(),
            policy_data: cfg.selector.policy_data,
            off_policy: if cfg.run.method == Method::M1 { OffPolicy::Gae } else { cfg.selector.off_policy },
            last_intrinsic: None,
        };
        algo.apply_progress();
        Ok(algo)
    }

    pub fn method(&self) -> Method {
        self.method
    }

    pub fn spaces(&self) -> &Spaces {
        &self.spaces
    }

    /// λ of the Policy Selector.
    pub fn lambda(&self) -> f32 {
        self.choices.lambda
    }

    /// Steps a selector choice holds on the actors (1: every step decides).
    pub fn segment(&self) -> u32 {
        self.choices.segment
    }

    /// r_i of the last update's steps, before scaling (M2, M3).
    pub fn last_intrinsic(&self) -> Option<&[f32]> {
        self.last_intrinsic.as_deref()
    }

    /// The observation statistics the actors normalise with.
    pub fn obs_norm(&self) -> &ObsNormalizer {
        &self.norm.obs
    }

    pub fn exploit_policy(&self) -> &ActorCritic {
        &self.exploit.ac
    }

    /// πe: present for M2 and M3.
    pub fn explore_policy(&self) -> Option<&ActorCritic> {
        self.explore.as_ref().map(|pe| &pe.ac)
    }

    /// One iteration on `batch` (collected under version `version`). `progress` ∈ [0, 1) is the
    /// share of iterations already done, for linear LR annealing.
    pub fn update(&mut self, batch: &Batch, version: u64, progress: f64) -> Result<UpdateStats> {
        let (n, d) = (batch.len(), self.spaces.obs_dim);
        anyhow::ensure!(n > 0, "empty batch");
        let mut stages = Stages(Vec::new(), Instant::now());
        let mut obs = vec![0f32; n * d];
        let mut next_obs = vec![0f32; n * d];
        self.norm.obs.normalize(&batch.obs, &mut obs)?;
        self.norm.obs.normalize(&batch.next_obs, &mut next_obs)?;
        stages.done("normalise");

        let mut stats = UpdateStats {
            batch_steps: n,
            policy_lag_mean: batch.total_lag as f64 / batch.segments.len().max(1) as f64,
            reward_raw_mean: mean(&batch.rewards),
            selector: SelectorStats::of(&batch.kl, &batch.selected),
            ..UpdateStats::default()
        };
        let actions = unit_actions(&batch.actions, &self.spaces);
        let imitation = self.train_gail(&obs, &actions, &mut stats, &mut stages)?;
        let stuck_rewards = self.stuck_rewards(batch, imitation.as_deref());
        let extrinsic = self.extrinsic_stream(batch, imitation, &mut stats)?;
        stages.done("rewards");

        if let Some(pe) = &self.explore {
            stats.selector_mismatch = self.selector_mismatch(&pe.ac, batch, &obs, version)?;
            stages.done("selector");
        }
        let streams = Streams { obs: &obs, next_obs: &next_obs, unit_actions: &actions, extrinsic: &extrinsic };
        self.train_policies(batch, &streams, progress, &mut stats, &mut stages)?;
        self.norm.obs.update(&batch.obs)?;
        stages.done("obs_stats");
        if let Some(schedule) = self.choices.schedule.as_mut() {
            stats.own_reward = schedule.observe(&batch.selected, stuck_rewards.as_deref().unwrap_or(&batch.rewards));
            self.choices.target = Some(schedule.share());
        }
        self.follow_progress(batch, stuck_rewards.as_deref(), &mut stats);
        if self.choices.schedule.is_some() || self.improving.is_some() {
            stats.target_share = self.choices.target;
        }
        if let Some(share) = self.choices.target {
            if let Some(lambda) = self.adapt_lambda(batch, share)? {
                self.choices.lambda = lambda;
                stats.lambda_next = Some(lambda as f64);
            }
            stages.done("lambda");
        }
        stats.timings = stages.0;
        Ok(stats)
    }

    /// M3: trains the discriminator on the batch against as many demonstration pairs, then
    /// r_gail from the trained model.
    fn train_gail(
        &mut self,
        obs: &[f32],
        actions: &[f32],
        stats: &mut UpdateStats,
        stages: &mut Stages,
    ) -> Result<Option<Vec<f32>>> {
        let Some(Imitation { gail, demos, expert_actions }) = self.gail.as_mut() else { return Ok(None) };
        let pairs = Pairs { obs, actions };
        let norm = &self.norm.obs;
        let normalize = |raw: &[f32], out: &mut [f32]| -> Result<()> { Ok(norm.normalize(raw, out)?) };
        stats.gail = Some(gail.train(&pairs, &demos.obs, expert_actions, &normalize).context("GAIL update")?);
        let r = gail.rewards(&pairs).context("GAIL rewards")?;
        stats.gail_raw_mean = mean(&r);
        stages.done("gail");
        Ok(Some(r))
    }

    /// The progress test's reward per step when it is not the env's (`None`): w_env·r_env +
    /// w_gail·r_gail before either is scaled, since the scalers move over time.
    fn stuck_rewards(&self, batch: &Batch, gail: Option<&[f32]>) -> Option<Vec<f32>> {
        let signal = match (&self.choices.schedule, &self.improving) {
            (Some(_), _) => self.choices.stuck_signal,
            (_, Some(rule)) => rule.signal(),
            _ => return None,
        };
        let (StuckSignal::Extrinsic, Some(g)) = (signal, gail) else { return None };
        Some(
            batch
                .rewards
                .iter()
                .zip(g)
                .map(|(r, g)| self.reward.env_weight * r + self.reward.gail_weight * g)
                .collect(),
        )
    }

    /// r_x = w_env · r̃_env (+ w_gail · r̃_gail) for πi, each stream scaled by its own per-actor
    /// return scaler before the weighted sum.
    fn extrinsic_stream(
        &mut self,
        batch: &Batch,
        imitation: Option<Vec<f32>>,
        stats: &mut UpdateStats,
    ) -> Result<Vec<f32>> {
        let gamma = self.exploit.cfg.gamma as f64;
        let mut extrinsic: Vec<f32> = batch.rewards.iter().map(|r| r * self.reward.env_weight).collect();
        if self.reward.normalize {
            returns::scale(&mut self.norm.extrinsic, &mut extrinsic, batch, gamma).context("scaling the env reward")?;
        }
        if let (Some(mut g), Some(im)) = (imitation, self.gail.as_ref()) {
            if im.gail.cfg.normalize_reward {
                returns::scale(&mut self.norm.gail, &mut g, batch, gamma).context("scaling the GAIL reward")?;
            }
            stats.gail_scaled_mean = mean(&g);
            extrinsic.iter_mut().zip(&g).for_each(|(x, g)| *x += self.reward.gail_weight * g);
        }
        stats.reward_scaled_mean = mean(&extrinsic);
        Ok(extrinsic)
    }

    /// PPO on πi from r_x, then self-imitation; for M2/M3, beside it on a second thread the ICM,
    /// r̃_i and PPO on πe from it (its advantage plus β times πi's extrinsic one when
    /// `explore.extrinsic_weight` = β > 0).
    fn train_policies(
        &mut self,
        batch: &Batch,
        s: &Streams<'_>,
        progress: f64,
        stats: &mut UpdateStats,
        stages: &mut Stages,
    ) -> Result<()> {
        let cfg = &self.exploit.cfg;
        let lr = if cfg.anneal_lr { ((1.0 - progress) * cfg.learning_rate as f64) as f32 } else { cfg.learning_rate };
        let gamma = cfg.gamma;
        stats.learning_rate = lr;
        let own = self.policy_data == PolicyData::Own;
        let (x, bonus_side, intrinsic_targets) = self.exploit_targets(s, batch, gamma)?;
        let Algo { exploit, explore, curiosity, bonus, sil, norm, explore_cfg, off_policy, last_intrinsic, .. } = self;
        let mut exploit_side = || -> Result<(PolicyStats, Option<(SilStats, f64)>)> {
            let pi = train_policy(exploit, s.obs, &x, batch, own.then_some(EXPLOIT), lr).context("PPO update of πi")?;
            let Some(sil) = sil.as_mut().filter(|s| s.active()) else { return Ok((pi, None)) };
            let start = Instant::now();
            sil.add(batch, s.extrinsic, gamma);
            let st = sil.train(exploit, &norm.obs).context("self-imitation of πi")?;
            Ok((pi, Some((st, start.elapsed().as_secs_f64()))))
        };
        let (pi, si) = match (explore.as_mut(), curiosity.as_mut()) {
            (Some(pe), Some(curiosity)) => {
                let explorer =
                    Explorer { pe, curiosity, scalers: &mut norm.intrinsic, cfg: explore_cfg, off_policy: *off_policy };
                let explore_side = || explorer.train(s, batch, &x.advantages, own.then_some(EXPLORE), lr, gamma);
                // The two sides read the same batch and write disjoint state: one thread each. In
                // sync mode the actors wait for the weights, so both cores are free.
                let (exploit, explore) = std::thread::scope(|scope| {
                    let other = scope.spawn(explore_side);
                    (exploit_side(), other.join())
                });
                let (side, e) = explore.map_err(|_| anyhow::anyhow!("the πe update thread panicked"))??;
                stats.explore = Some(e);
                stages.done("policies");
                side.record(stats, stages, last_intrinsic);
                exploit?
            }
            _ => {
                // PPO + RND: V_i learns beside πi's PPO, on the other core.
                let (exploit, critic) = match bonus.as_mut() {
                    Some(b) => std::thread::scope(|scope| {
                        let other = scope.spawn(|| b.train_critic(s.obs, intrinsic_targets, lr));
                        (exploit_side(), other.join())
                    }),
                    None => (exploit_side(), Ok(Ok(None))),
                };
                stats.intrinsic_value_loss =
                    critic.map_err(|_| anyhow::anyhow!("the intrinsic value thread panicked"))??;
                stages.done("exploit");
                if let Some(side) = bonus_side {
                    side.record(stats, stages, last_intrinsic);
                }
                exploit?
            }
        };
        stats.exploit = pi;
        if let Some((st, secs)) = si {
            stats.sil = Some(st);
            stages.record("sil", secs);
        }
        Ok(())
    }

    /// πi's targets: from r_x alone, or under `[bonus]` with the curiosity model trained and its
    /// r_i folded in (and V_i's targets for PPO + RND).
    fn exploit_targets(
        &mut self,
        s: &Streams<'_>,
        batch: &Batch,
        gamma: f32,
    ) -> Result<(Targets, Option<IntrinsicSide>, Option<IntrinsicTargets>)> {
        match (self.bonus.as_mut(), self.curiosity.as_mut()) {
            (Some(bonus), Some(curiosity)) => {
                let side = intrinsic_stream(curiosity, &mut self.norm.intrinsic, s, batch, gamma)?;
                let (x, t) = bonus.targets(&mut self.exploit, s, &side.scaled, batch)?;
                Ok((x, Some(side), t))
            }
            _ => {
                let x =
                    targets(&mut self.exploit, s, s.extrinsic, batch, true, self.off_policy).context("GAE of πi")?;
                Ok((x, None, None))
            }
        }
    }

    /// Adaptive λ: the (1 − share)-quantile of D over the batch's states, normalised with the
    /// statistics the next weights ship, under the updated policies.
    fn adapt_lambda(&self, batch: &Batch, share: f64) -> Result<Option<f32>> {
        let Some(pe) = &self.explore else { return Ok(None) };
        let n = batch.len();
        let mut obs = vec![0f32; n * self.spaces.obs_dim];
        self.norm.obs.normalize(&batch.obs, &mut obs)?;
        let mut d = selector::divergences(&self.exploit.ac, &pe.ac, &obs, n, &mut MlpWork::default())?;
        d.sort_by(f64::total_cmp);
        let lambda = d[((n - 1) as f64 * (1.0 - share)).round() as usize] as f32;
        // A non-finite λ would make every actor refuse the next weights.
        anyhow::ensure!(lambda.is_finite(), "adaptive λ: D = KL(πi ‖ πe) is not finite on this batch");
        Ok(Some(lambda))
    }

    /// Share of the steps made by version `version` (whose policies the learner still holds)
    /// where the actor's recorded choice differs from the learner's own selector. Near-zero
    /// in a healthy run: float rounding can flip a state whose D sits at λ. `None` when choices
    /// are held (`segment` ≠ 1): a held step's choice was made at its segment's first step, which
    /// may lie in an earlier chunk.
    fn selector_mismatch(&self, pe: &ActorCritic, batch: &Batch, obs: &[f32], version: u64) -> Result<Option<f64>> {
        if self.choices.segment != 1 {
            return Ok(None);
        }
        let d = self.spaces.obs_dim;
        let (mut checked, mut differ) = (0usize, 0usize);
        let mut work = MlpWork::default();
        for s in batch.segments.iter().filter(|s| s.version == version) {
            let rows = s.start..s.start + s.t * s.k;
            let kl =
                selector::divergences(&self.exploit.ac, pe, &obs[rows.start * d..rows.end * d], rows.len(), &mut work)?;
            differ += kl
                .iter()
                .zip(&batch.selected[rows.clone()])
                .filter(|(&k, &sel)| selector::choose(k, self.choices.lambda) != sel)
                .count();
            checked += rows.len();
        }
        Ok((checked > 0).then(|| differ as f64 / checked as f64))
    }
}

mod bonus;
mod improving;
mod intrinsic;
mod parts;
mod rows;
mod targets;
use bonus::{Bonus, IntrinsicTargets};
use improving::Improving;
use intrinsic::{intrinsic_stream, Explorer, IntrinsicSide};
pub use parts::{Choices, Normalisers, RewardMix};
use rows::{train_policy, unit_actions};
use targets::{targets, Targets};

#[cfg(test)]
mod tests;
