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

/// The chunks of version `v`'s batch, in a fixed order (actor id, then arrival) so that a sync
/// run is reproducible from its seed: until `rollout.batch_steps` steps are in, or in sync mode
/// every live actor has delivered and no chunk came for 5 s (some actors died).
pub(super) async fn batch(
    lp: &mut Loop,
    spaces: &Spaces,
    v: u64,
    plan: &RolloutPlan,
    state: &TrainState,
    clock: &Clock,
) -> Result<Vec<Rollout>> {
    let cfg = lp.cfg.clone();
    let mut chunks: BTreeMap<String, Vec<Rollout>> = BTreeMap::new();
    let mut steps = 0u64;
    let mut last_chunk = Instant::now();
    loop {
        let ready = steps >= cfg.rollout.batch_steps
            || (steps > 0 && plan.sync && last_chunk.elapsed() > Duration::from_secs(5) && {
                // Partial batch: every live registered actor has delivered (some died).
                lp.actors.iter().filter(|(_, a)| a.alive).all(|(id, _)| chunks.contains_key(id))
            });
        if ready {
            break;
        }
        lp.send_resyncs(v, &chunks).await?;
        let Some(event) = lp.next_event(TICK).await? else {
            clock.show_progress(lp, state);
            continue;
        };
        let Some(r) = lp.handle(event, Some(spaces)).await? else { continue };
        let Some(num_envs) = lp.actors.get(&r.actor_id).map(|a| a.num_envs) else {
            // Only an actor whose Hello was accepted may fill a share of the batch: a valid
            // certificate alone must not let a client train the policy on its data.
            Counters::bump(&lp.counters.refused, 1);
            continue;
        };
        if (r.t, r.k) != (plan.steps_per_chunk, num_envs) {
            // T·K beyond the plan and its Hello would let one actor fill the batch alone.
            Counters::bump(&lp.counters.refused, 1);
            lp.progress.suspend(|| {
                tracing::warn!(
                    "refused a chunk of {} of T = {}, K = {}: the plan's T is {}, its Hello's K {num_envs}",
                    r.actor_id,
                    r.t,
                    r.k,
                    plan.steps_per_chunk
                )
            });
            continue;
        }
        let dims = (spaces.obs_dim, spaces.act_dim);
        let admitted = admit_chunk(&lp.counters, dims, v, &r, cfg.rollout.mode, cfg.rollout.max_policy_lag);
        lp.chunk_outcome(&r.actor_id, admitted, r.policy_version < v);
        if !admitted {
            continue;
        }
        if let Err(refusal) = guard::check_chunk(&r, &cfg.guard) {
            lp.refuse_chunk(&r.actor_id, &refusal)?;
            continue;
        }
        lp.guard.admitted(&r.actor_id);
        let entry = chunks.entry(r.actor_id.clone()).or_default();
        if plan.sync && !entry.is_empty() {
            Counters::bump(&lp.counters.stale, 1); // a second chunk of one version in sync mode
            continue;
        }
        steps += (r.t * r.k) as u64;
        entry.push(r);
        last_chunk = Instant::now();
    }
    Ok(chunks.into_values().flatten().collect())
}
