//! A training run, the paper's Algorithm 1 over the network: publish the policies, collect a
//! batch with the Policy Selector on the actors, update (ICM, GAIL, PPO on πi and πe), report,
//! checkpoint, and stop at the step budget or once the selector keeps choosing πi.
//!
//! Ingest decodes and validates on zenoh's receive path into a bounded per-actor queue that
//! the loop drains; the update runs on a blocking thread, so serving weights and receiving
//! never stall behind it and a flood cannot grow memory without bound.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use valex_protocol::{encode, Message, RolloutPlan};

use super::checkpoint::{self, TrainState};
use super::events::{final_eval, EvalResult, Loop};
use super::metrics::trained_chunks;
use super::report::{Clock, Report, Timing};
use super::{collect, setup};
use crate::config::{Config, Mode};
use crate::method::{Algo, UpdateStats};
use crate::rl::batch::Batch;
use crate::wire;

/// Result of a finished run, printed by the CLI.
#[derive(Debug)]
pub struct Summary {
    pub run_dir: PathBuf,
    pub iterations: u64,
    pub global_step: u64,
    pub wall_s: f64,
    pub eval: Option<EvalResult>,
}

/// Trains per `cfg`; with `resume`, continues from the newest checkpoint in the run folder.
pub async fn train(cfg: Config, resume: bool, overwrite: bool) -> Result<Summary> {
    let (run_dir, restored) = setup::prepare(&cfg, resume, overwrite)?;
    let (mut lp, services) = setup::start(&cfg, &run_dir).await?;
    let result = run_loop(&mut lp, restored).await;
    setup::stop(lp, services).await;
    result
}

/// Algorithm 1: one iteration per policy version until the step budget is spent.
async fn run_loop(lp: &mut Loop, restored: Option<(Algo, TrainState)>) -> Result<Summary> {
    let cfg = lp.cfg.clone();
    let plan = RolloutPlan { steps_per_chunk: cfg.rollout.steps_per_chunk()?, sync: cfg.rollout.mode == Mode::Sync };
    // Initialise πi, πe, the ICM and the discriminator — or restore them — for the run's spaces.
    let (mut algo, mut state) = match restored {
        Some(r) => r,
        None => {
            let spaces = collect::first_spaces(lp).await?;
            (Algo::new(&cfg, spaces.clone())?, TrainState::new(spaces))
        }
    };
    setup::record_layout(lp, &algo.spaces().obs_layout)?;
    let clock = Clock::new(&state);
    lp.progress.set_position(state.global_step);
    let mut report = Report::open(lp, &algo)?;
    while state.global_step < cfg.run.total_steps {
        let v = state.version;
        // The actors act with πi and πe of version v, choosing between them by KL(πi ‖ πe) > λ.
        lp.out.publish_weights(v, weights_message(&algo, v, plan.clone())?).await?;
        lp.published = v;
        let collect_start = Instant::now();
        let chunks = collect::batch(lp, algo.spaces(), v, &plan, &state, &clock).await?;
        let collect_s = collect_start.elapsed().as_secs_f64();
        lp.count_episodes(v);
        // Train the ICM (r_i) and the discriminator (r_gail), then πi on r_x and πe on r_i.
        let batch = Batch::assemble(&chunks, v);
        let trained = trained_chunks(&chunks);
        drop(chunks);
        let progress = state.iteration as f64 / cfg.num_iterations() as f64;
        let update_start = Instant::now();
        let (returned, batch, stats) = update(algo, batch, v, progress, state.iteration + 1).await?;
        algo = returned;
        algo.check_skipped_steps(cfg.guard.max_skipped_steps)
            .with_context(|| format!("update of iteration {}", state.iteration + 1))?;
        let timing = Timing { collect_s, update_s: update_start.elapsed().as_secs_f64() };
        let stop_early = advance(lp, &algo, &mut state, &stats, &clock);
        let last = state.global_step >= cfg.run.total_steps || stop_early;
        report.visits(lp, &algo, &batch, &state, last)?;
        drop(batch);
        report.iteration(lp, &algo, &state, &stats, (v, trained), timing)?;
        clock.show_progress(lp, &state);
        if stop_early {
            log_early_stop(lp, &state);
        }
        between_iterations(lp, &algo, &state, last).await?;
        if stop_early {
            break;
        }
    }
    let summary = finish(lp, &algo, &state, plan, &clock).await?;
    report.leftover_evals(lp, &state)?;
    Ok(summary)
}

/// Weights `v` of `algo`, encoded, once they pass the checks every actor's decoder makes: an
/// actor drops a message with a non-finite value, so publishing one would only make every actor
/// wait (docs/design.md §2 "Bad numbers").
fn weights_message(algo: &Algo, v: u64, plan: RolloutPlan) -> Result<Vec<u8>> {
    let w = wire::weights(algo, v, plan);
    w.validate().with_context(|| format!("weights v{v} would be refused by every actor: not published"))?;
    Ok(encode(&w))
}

/// The update on a blocking thread (it takes the cores while the async side keeps serving).
async fn update(
    mut algo: Algo,
    batch: Batch,
    v: u64,
    progress: f64,
    iteration: u64,
) -> Result<(Algo, Batch, UpdateStats)> {
    let (algo, batch, stats) = tokio::task::spawn_blocking(move || {
        let stats = algo.update(&batch, v, progress);
        (algo, batch, stats)
    })
    .await
    .context("update thread panicked")?;
    Ok((algo, batch, stats.with_context(|| format!("update of iteration {iteration}"))?))
}

/// Counts the iteration; returns whether the selector's stop rule has fired: the exploit share
/// reached `selector.stop_exploit_share` in `selector.stop_iterations` iterations in a row.
fn advance(lp: &mut Loop, algo: &Algo, state: &mut TrainState, stats: &UpdateStats, clock: &Clock) -> bool {
    let cfg = &lp.cfg;
    state.iteration += 1;
    state.version += 1;
    state.global_step += stats.batch_steps as u64;
    state.wall_s = clock.wall_s();
    let share = stats.selector.exploit_share;
    let stop_share = cfg.selector.stop_exploit_share.filter(|_| algo.explore_policy().is_some());
    state.exploit_streak = if stop_share.is_some_and(|t| share >= t) { state.exploit_streak + 1 } else { 0 };
    let stop = state.exploit_streak >= cfg.selector.stop_iterations && stop_share.is_some();
    lp.selector = algo.explore_policy().is_some().then_some((share, stats.selector.kl_mean));
    stop
}

fn log_early_stop(lp: &Loop, state: &TrainState) {
    let share = lp.cfg.selector.stop_exploit_share.unwrap_or_default();
    lp.progress.suspend(|| {
        tracing::info!(
            "stopping early at step {}: exploit share ≥ {share} for {} iterations (selector.stop_exploit_share)",
            state.global_step,
            state.exploit_streak
        )
    });
}

/// Every `checkpoint.every_iterations` a checkpoint, every `eval.every_iterations` an
/// evaluation request (its results arrive while training goes on); the last iteration's are
/// [`finish`]'s.
async fn between_iterations(lp: &mut Loop, algo: &Algo, state: &TrainState, last: bool) -> Result<()> {
    let cfg = lp.cfg.clone();
    if cfg.checkpoint.every_iterations > 0 && state.iteration % cfg.checkpoint.every_iterations == 0 && !last {
        checkpoint::save(&lp.run_dir, algo, state, cfg.checkpoint.keep)?;
    }
    if cfg.eval.every_iterations > 0 && state.iteration % cfg.eval.every_iterations == 0 && !last {
        // The version is the one about to be published.
        lp.request_eval(state.version, state.global_step).await?;
    }
    Ok(())
}

/// Final weights, checkpoint, export and evaluation.
async fn finish(lp: &mut Loop, algo: &Algo, state: &TrainState, plan: RolloutPlan, clock: &Clock) -> Result<Summary> {
    let final_weights = weights_message(algo, state.version, plan)?;
    lp.out.publish_weights(state.version, final_weights).await?;
    lp.published = state.version;
    checkpoint::save(&lp.run_dir, algo, state, lp.cfg.checkpoint.keep)?;
    checkpoint::export_policy(&lp.run_dir, algo, state.version, state.global_step)?;
    let eval = final_eval(lp, state).await?;
    Ok(Summary {
        run_dir: lp.run_dir.clone(),
        iterations: state.iteration,
        global_step: state.global_step,
        wall_s: clock.wall_s(),
        eval,
    })
}
