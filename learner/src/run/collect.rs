//! Collection: the run's spaces from the first acceptable Hello, and one batch of chunks for a
//! policy version, admitted one by one as they arrive.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::Result;
use valex_protocol::{Rollout, RolloutPlan};

use super::events::{check_hello, Loop};
use super::guard;
use super::report::Clock;
use crate::method::Spaces;
use crate::net::admission::admit_chunk;
use crate::net::counters::Counters;
use crate::net::ingest::Event;
use crate::run::checkpoint::TrainState;
use crate::wire;

/// How long [`Loop::next_event`] waits before the loop looks at the clock again.
pub(super) const TICK: Duration = Duration::from_millis(500);

/// Waits for the first actor whose Hello fits the config: its spaces are the run's.
pub(super) async fn first_spaces(lp: &mut Loop) -> Result<Spaces> {
    loop {
        let Some(e) = lp.next_event(TICK).await? else { continue };
        match e {
            Event::Hello(h) if check_hello(&lp.cfg, None, &h).is_ok() => {
                lp.handle(Event::Hello(h.clone()), None).await?;
                return Ok(wire::spaces(&h));
            }
            e => {
                lp.handle(e, None).await?;
            }
        }
    }
}

/// No chunk for this long: in sync mode a partial batch may go (some actors died); in async mode
/// the share lifts (the other actors look stalled).
const STALL: Duration = Duration::from_secs(5);

/// The chunks of version `v`'s batch, in a fixed order (actor id, then arrival) so that a sync
/// run is reproducible from its seed: until `rollout.batch_steps` steps are in, or in sync mode
/// every live actor has delivered and no chunk came for 5 s (some actors died). In async mode an
/// actor fills at most its share of the batch ([`over_share`]); its further chunks wait for the
/// next batch, unless no chunk has come for 5 s.
pub(super) async fn batch(
    lp: &mut Loop,
    spaces: &Spaces,
    v: u64,
    plan: &RolloutPlan,
    state: &TrainState,
    clock: &Clock,
) -> Result<Vec<Rollout>> {
    let mut b = Filling { chunks: BTreeMap::new(), steps: 0, last_chunk: Instant::now(), lifted: false };
    for r in std::mem::take(&mut lp.deferred) {
        offer(lp, spaces, v, plan, &mut b, r)?;
    }
    let batch_steps = lp.cfg.rollout.batch_steps;
    loop {
        let ready = b.steps >= batch_steps
            || (b.steps > 0 && plan.sync && b.last_chunk.elapsed() > STALL && {
                // Partial batch: every live registered actor has delivered (some died).
                lp.actors.iter().filter(|(_, a)| a.alive).all(|(id, _)| b.chunks.contains_key(id))
            });
        if ready {
            break;
        }
        if !plan.sync && !b.lifted && b.last_chunk.elapsed() > STALL {
            b.lifted = true;
            for r in std::mem::take(&mut lp.deferred) {
                offer(lp, spaces, v, plan, &mut b, r)?;
            }
            continue;
        }
        lp.send_resyncs(v, &b.chunks).await?;
        let Some(event) = lp.next_event(TICK).await? else {
            clock.show_progress(lp, state);
            continue;
        };
        let Some(r) = lp.handle(event, Some(spaces)).await? else { continue };
        offer(lp, spaces, v, plan, &mut b, r)?;
    }
    Ok(b.chunks.into_values().flatten().collect())
}

/// A batch being filled.
struct Filling {
    chunks: BTreeMap<String, Vec<Rollout>>,
    steps: u64,
    last_chunk: Instant,
    /// Async: the share no longer binds (no chunk came for [`STALL`]).
    lifted: bool,
}

/// Whether a chunk of `chunk` steps would take an actor that already has `taken` steps in the
/// batch past its share, `batch_steps` over the `live` actors. An actor's first chunk always
/// fits, so a batch fills whatever the chunk size.
pub(super) fn over_share(taken: u64, chunk: u64, batch_steps: u64, live: usize) -> bool {
    taken > 0 && taken + chunk > batch_steps.div_ceil(live.max(1) as u64)
}

/// Admits one chunk into the batch, or keeps it for the next one, or drops it (counted).
fn offer(lp: &mut Loop, spaces: &Spaces, v: u64, plan: &RolloutPlan, b: &mut Filling, r: Rollout) -> Result<()> {
    let cfg = &lp.cfg;
    let Some(num_envs) = lp.actors.get(&r.actor_id).map(|a| a.num_envs) else {
        // Only an actor whose Hello was accepted may fill a share of the batch: a valid
        // certificate alone must not let a client train the policy on its data.
        Counters::bump(&lp.counters.refused, 1);
        return Ok(());
    };
    if (r.t, r.k) != (plan.steps_per_chunk, num_envs) {
        // T·K beyond the plan and its Hello would let one actor fill the batch alone. Refused as
        // a bad chunk: asked for again, and an actor that keeps sending them stops the run with
        // this reason rather than leaving a sync batch waiting for it.
        Counters::bump(&lp.counters.refused, 1);
        let what =
            format!("T = {}, K = {}: the plan's T is {}, its Hello's K {num_envs}", r.t, r.k, plan.steps_per_chunk);
        return lp.refuse_chunk(&r.actor_id, &guard::Refusal { field: "t_k", what });
    }
    let dims = (spaces.obs_dim, spaces.act_dim);
    let (mode, lag) = (cfg.rollout.mode, cfg.rollout.max_policy_lag);
    let admitted = admit_chunk(&lp.counters, dims, v, &r, mode, lag);
    lp.chunk_outcome(&r.actor_id, admitted, r.policy_version < v);
    if !admitted {
        return Ok(());
    }
    if let Err(refusal) = guard::check_chunk(&r, &lp.cfg.guard) {
        return lp.refuse_chunk(&r.actor_id, &refusal);
    }
    lp.guard.admitted(&r.actor_id);
    let chunk = (r.t * r.k) as u64;
    let taken: u64 = b.chunks.get(&r.actor_id).map_or(0, |c| c.iter().map(|c| (c.t * c.k) as u64).sum());
    if plan.sync && taken > 0 {
        Counters::bump(&lp.counters.stale, 1); // a second chunk of one version in sync mode
        return Ok(());
    }
    let live = lp.actors.values().filter(|a| a.alive).count();
    if !plan.sync && !b.lifted && over_share(taken, chunk, lp.cfg.rollout.batch_steps, live) {
        // One actor (fast, or flooding) fills no more than its share; the rest waits, at most a
        // share of it, for the next batch, where the lag rule judges it again.
        let waiting: u64 = lp.deferred.iter().filter(|c| c.actor_id == r.actor_id).map(|c| (c.t * c.k) as u64).sum();
        if waiting + chunk <= lp.cfg.rollout.batch_steps.div_ceil(live.max(1) as u64) {
            lp.deferred.push(r);
        } else {
            Counters::bump(&lp.counters.stale, 1);
        }
        return Ok(());
    }
    b.steps += chunk;
    b.chunks.entry(r.actor_id.clone()).or_default().push(r);
    b.last_chunk = Instant::now();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::over_share;

    #[test]
    fn an_actor_fills_at_most_its_share_but_always_one_chunk() {
        // 2048 steps over 2 live actors: 1024 each, chunks of 256.
        assert!(!over_share(0, 256, 2048, 2));
        assert!(!over_share(768, 256, 2048, 2));
        assert!(over_share(1024, 256, 2048, 2), "before: one fast actor could fill the whole batch");
        // A chunk larger than the share still fits when it is the actor's first.
        assert!(!over_share(0, 4096, 2048, 2));
        // Alone, an actor fills the batch.
        assert!(!over_share(1792, 256, 2048, 1));
        assert!(!over_share(256, 256, 2048, 0), "no live actor counted: the batch is the share");
    }
}
