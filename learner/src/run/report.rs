//! What each iteration reports: a row of `metrics.jsonl` (and TensorBoard), the chunks it
//! trained on (`batches.jsonl`), a policy snapshot every `snapshots.every_iterations`, where
//! training went every `visits.every_iterations` (`visits.jsonl`), and the progress line.

use std::collections::VecDeque;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::{json, Map, Value};

use super::checkpoint::TrainState;
use super::events::{EvalResult, Loop};
use super::metrics::MetricsWriter;
use crate::method::{Algo, UpdateStats};
use crate::net::ingest;
use crate::rl::batch::Batch;
use crate::rl::visits::{Steps, Visits};

/// The run's clocks: wall time before this process (a resumed run's) and since it started.
pub(super) struct Clock {
    started: Instant,
    wall_before: f64,
    start_step: u64,
}

impl Clock {
    pub(super) fn new(state: &TrainState) -> Clock {
        Clock { started: Instant::now(), wall_before: state.wall_s, start_step: state.global_step }
    }

    /// Seconds the run has trained, across resumes.
    pub(super) fn wall_s(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// The progress bar: steps, this process's SPS, recent return, the selector, live actors.
    pub(super) fn show_progress(&self, lp: &Loop, state: &TrainState) {
        lp.progress.set_position(state.global_step.min(lp.cfg.run.total_steps));
        let elapsed = self.started.elapsed().as_secs_f64().max(1e-9);
        let sps = (state.global_step - self.start_step) as f64 / elapsed;
        let live = lp.actors.values().filter(|a| a.alive).count();
        let ret = lp.recent_return().map(|r| format!("{r:.1}")).unwrap_or_else(|| "-".into());
        let selector = lp.selector.map(|(s, d)| format!("  exploit {:.0}%  D {d:.3}", 100.0 * s)).unwrap_or_default();
        lp.progress.set_message(format!("it {}  SPS {sps:.0}  return {ret}{selector}  actors {live}", state.iteration));
    }
}

/// Seconds an iteration spent collecting and updating.
pub(super) struct Timing {
    pub(super) collect_s: f64,
    pub(super) update_s: f64,
}

/// The run's report files, open for appending.
pub(super) struct Report {
    metrics: MetricsWriter,
    /// The grid of raw states snapshots are taken on, when `[snapshots]` is on.
    snapshot_states: Option<Vec<f32>>,
    visits: Option<Visits>,
}

impl Report {
    pub(super) fn open(lp: &Loop, algo: &Algo) -> Result<Report> {
        let cfg = &lp.cfg;
        let snapshot_states = if cfg.snapshots.every_iterations > 0 {
            Some(cfg.snapshots.grid(algo.spaces().obs_dim).context("snapshots")?)
        } else {
            None
        };
        cfg.visits.validate(algo.spaces().obs_dim)?;
        let visits = (cfg.visits.every_iterations > 0).then(|| Visits::new(cfg.visits.clone()));
        Ok(Report { metrics: MetricsWriter::open(&lp.run_dir)?, snapshot_states, visits })
    }

    /// Adds the batch iteration `state.iteration` trained on to the visits window; at the
    /// window's end, or the run's `last` iteration, appends it to `visits.jsonl`.
    pub(super) fn visits(
        &mut self,
        lp: &Loop,
        algo: &Algo,
        batch: &Batch,
        state: &TrainState,
        last: bool,
    ) -> Result<()> {
        let Some(v) = self.visits.as_mut() else { return Ok(()) };
        let steps = Steps {
            obs: &batch.obs,
            obs_dim: batch.obs_dim,
            kl: &batch.kl,
            selected: &batch.selected,
            intrinsic: algo.last_intrinsic(),
        };
        v.add(&steps);
        let every = lp.cfg.visits.every_iterations;
        if state.iteration % every != 0 && !last {
            return Ok(());
        }
        let stamp = json!({"iteration": state.iteration, "global_step": state.global_step});
        let row = v.take(algo.explore_policy().is_some(), stamp);
        append_line(&lp.run_dir.join("visits.jsonl"), &row)
    }

    /// Writes what iteration `state.iteration` (trained on `trained`, chunks of version `v`)
    /// reports, and the evaluations that finished meanwhile.
    pub(super) fn iteration(
        &mut self,
        lp: &mut Loop,
        algo: &Algo,
        state: &TrainState,
        stats: &UpdateStats,
        (v, trained): (u64, Vec<Value>),
        t: Timing,
    ) -> Result<()> {
        let mut row = Map::new();
        row.insert("iteration".into(), json!(state.iteration));
        row.insert("global_step".into(), json!(state.global_step));
        row.insert("policy_version".into(), json!(state.version));
        row.insert("wall_s".into(), json!(state.wall_s));
        row.insert("time/collect_s".into(), json!(t.collect_s));
        row.insert("time/update_s".into(), json!(t.update_s));
        row.insert("time/sps".into(), json!(stats.batch_steps as f64 / (t.collect_s + t.update_s)));
        episode_figures(lp, &mut row);
        for (k, x) in stats.scalars() {
            row.insert(k, if x.is_finite() { json!(x) } else { Value::Null });
        }
        ingest::metrics(&lp.counters, &lp.ingest.queue, &mut row);
        lp.guard.metrics(&mut row);
        for (model, s) in algo.skipped_steps() {
            row.insert(format!("guard/skipped_steps/{model}"), json!(s.total));
        }
        lp.collect_finished_evals();
        eval_figures(&mut lp.evaluated, &mut row);
        self.metrics.record(&row)?;
        self.metrics.record_batch(state.iteration, v, trained)?;
        if let Some(states) = &self.snapshot_states {
            let every = lp.cfg.snapshots.every_iterations;
            if state.iteration % every == 0 || state.iteration == 1 {
                write_snapshot(&lp.run_dir, algo, states, state)?;
            }
        }
        Ok(())
    }
}

/// Training episodes: how many, and the recent ones' mean return, length and success rate.
fn episode_figures(lp: &Loop, row: &mut Map<String, Value>) {
    row.insert("charts/episodes".into(), json!(lp.episodes_total));
    if let Some(r) = lp.recent_return() {
        row.insert("charts/episodic_return".into(), json!(r));
        let l = lp.recent_lengths.iter().map(|&l| l as f64).sum::<f64>() / lp.recent_lengths.len() as f64;
        row.insert("charts/episodic_length".into(), json!(l));
    }
    if !lp.recent_successes.is_empty() {
        let n = lp.recent_successes.len() as f64;
        row.insert("charts/success_rate".into(), json!(lp.recent_successes.iter().filter(|&&s| s).count() as f64 / n));
    }
}

/// The oldest evaluation (of πi, deterministic) whose episodes are all in and that no row has
/// reported yet.
fn eval_figures(evaluated: &mut VecDeque<EvalResult>, row: &mut Map<String, Value>) {
    if let Some(ev) = evaluated.pop_front() {
        eval_row(&ev, row);
    }
}

fn eval_row(ev: &EvalResult, row: &mut Map<String, Value>) {
    row.insert("eval/return_mean".into(), json!(ev.summary.mean));
    row.insert("eval/return_min".into(), json!(ev.summary.returns.iter().copied().fold(f64::INFINITY, f64::min)));
    row.insert("eval/global_step".into(), json!(ev.global_step));
    row.insert("eval/return_std".into(), json!(ev.summary.std));
    row.insert("eval/policy_version".into(), json!(ev.policy_version));
    if let Some(s) = ev.summary.success_rate {
        row.insert("eval/success_rate".into(), json!(s));
    }
}

impl Report {
    /// After the final evaluation: the evaluations no iteration row took (they finished in the
    /// last iterations or during the final one), each as a row of its own at the last step.
    pub(super) fn leftover_evals(&mut self, lp: &mut Loop, state: &TrainState) -> Result<()> {
        lp.collect_finished_evals();
        while let Some(ev) = lp.evaluated.pop_front() {
            let mut row = Map::new();
            row.insert("iteration".into(), json!(state.iteration));
            row.insert("global_step".into(), json!(state.global_step));
            eval_row(&ev, &mut row);
            self.metrics.record(&row)?;
        }
        Ok(())
    }
}

/// Appends one line to `snapshots.jsonl`: the policies over the configured grid after this
/// iteration's update.
fn write_snapshot(run_dir: &Path, algo: &Algo, states: &[f32], state: &TrainState) -> Result<()> {
    let mut v = algo.snapshot(states).context("policy snapshot")?;
    v["iteration"] = json!(state.iteration);
    v["global_step"] = json!(state.global_step);
    v["policy_version"] = json!(state.version);
    append_line(&run_dir.join("snapshots.jsonl"), &v)
}

fn append_line(path: &Path, v: &Value) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    writeln!(f, "{v}").with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use valex_protocol::EpisodeStats;

    fn evaluated(version: u64, ret: f64) -> EvalResult {
        let ep = EpisodeStats {
            actor_id: "a".into(),
            policy_version: version,
            env_index: 0,
            episode_return: ret,
            length: 1,
            success: None,
            exploit_share: 1.0,
            eval_request: Some(version),
        };
        EvalResult::from_episodes(version, 100 * version, &[ep])
    }

    #[test]
    fn two_evaluations_finished_together_reach_two_rows() {
        // Before: both went into one row and the second overwrote the first.
        let mut q: VecDeque<EvalResult> = [evaluated(2, 5.0), evaluated(4, 9.0)].into();
        let (mut first, mut second) = (Map::new(), Map::new());
        eval_figures(&mut q, &mut first);
        eval_figures(&mut q, &mut second);
        assert_eq!((first["eval/policy_version"].as_u64(), first["eval/return_mean"].as_f64()), (Some(2), Some(5.0)));
        assert_eq!((second["eval/policy_version"].as_u64(), second["eval/global_step"].as_u64()), (Some(4), Some(400)));
        assert!(q.is_empty());
    }
}
