//! Batch assembly: how accepted chunks become one flat batch (which chunks are accepted is
//! `net::admission`). Pure data movement — no networks here.

use valex_protocol::Rollout;

/// Accepted chunks flattened chunk after chunk, each chunk time-major `(t, k)`, so GAE can run
/// per chunk on its own contiguous segment.
#[derive(Debug, Default, Clone)]
pub struct Batch {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `(N, D)` raw s_t.
    pub obs: Vec<f32>,
    /// `(N, D)` raw true s_{t+1}: the next row's observation, or the final observation where the
    /// step ended an episode (truncation bootstraps and ICM's s' both need the true one).
    pub next_obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub behavior_logp: Vec<f32>,
    pub selected: Vec<u8>,
    pub kl: Vec<f32>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<u8>,
    pub truncated: Vec<u8>,
    /// Per chunk: (actor id, T, K, first row, version). Rows of chunk c are `start .. start + T·K`.
    pub segments: Vec<Segment>,
    /// Sum over chunks of (current version − chunk version).
    pub total_lag: u64,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Segment {
    pub actor: String,
    pub t: usize,
    pub k: usize,
    pub start: usize,
    /// Policy version that made the chunk.
    pub version: u64,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.behavior_logp.len()
    }

    pub fn is_empty(&self) -> bool {
        self.behavior_logp.is_empty()
    }

    /// Flattens `chunks` in the order given (the runner sorts them for reproducibility).
    /// Every chunk must have the batch's dimensions: the runner checked them at admission.
    pub fn assemble(chunks: &[Rollout], current_version: u64) -> Batch {
        let (d, a) = chunks.first().map(|c| (c.obs_dim as usize, c.act_dim as usize)).unwrap_or((0, 0));
        let n: usize = chunks.iter().map(|c| (c.t * c.k) as usize).sum();
        let mut b = Batch {
            obs_dim: d,
            act_dim: a,
            obs: Vec::with_capacity(n * d),
            next_obs: Vec::with_capacity(n * d),
            actions: Vec::with_capacity(n * a),
            ..Batch::default()
        };
        for c in chunks {
            debug_assert_eq!((c.obs_dim as usize, c.act_dim as usize), (d, a));
            let (t, k) = (c.t as usize, c.k as usize);
            b.segments.push(Segment { actor: c.actor_id.clone(), t, k, start: b.len(), version: c.policy_version });
            b.total_lag += current_version.saturating_sub(c.policy_version);
            let steps = t * k;
            b.obs.extend_from_slice(&c.obs[..steps * d]);
            let mut done_row = 0;
            for i in 0..steps {
                if c.terminated[i] | c.truncated[i] != 0 {
                    b.next_obs.extend_from_slice(&c.final_obs[done_row * d..(done_row + 1) * d]);
                    done_row += 1;
                } else {
                    b.next_obs.extend_from_slice(&c.obs[(i + k) * d..(i + k + 1) * d]);
                }
            }
            b.actions.extend_from_slice(&c.actions);
            b.behavior_logp.extend_from_slice(&c.behavior_logp);
            b.selected.extend_from_slice(&c.selected);
            b.kl.extend_from_slice(&c.kl);
            b.rewards.extend_from_slice(&c.rewards);
            b.terminated.extend_from_slice(&c.terminated);
            b.truncated.extend_from_slice(&c.truncated);
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use valex_protocol::{golden, AnyMessage};

    fn sample() -> Rollout {
        match golden::samples().into_iter().find(|(n, _)| *n == "rollout").unwrap().1 {
            AnyMessage::Rollout(r) => r,
            _ => unreachable!(),
        }
    }

    #[test]
    fn next_obs_is_the_true_successor() {
        // Golden rollout: T=3, K=2, D=4; env 1 terminates at t=0, env 0 truncates at t=2.
        let r = sample();
        let b = Batch::assemble(std::slice::from_ref(&r), 7);
        let d = 4;
        assert_eq!(b.len(), 6);
        assert_eq!(b.obs, r.obs[..6 * d]);
        // (t=0,k=0): not done -> obs row (t=1,k=0) = flat row 2.
        assert_eq!(&b.next_obs[0..d], &r.obs[2 * d..3 * d]);
        // (t=0,k=1): terminated -> final_obs row 0.
        assert_eq!(&b.next_obs[d..2 * d], &r.final_obs[0..d]);
        // (t=2,k=0): truncated -> final_obs row 1.
        assert_eq!(&b.next_obs[4 * d..5 * d], &r.final_obs[d..2 * d]);
        // (t=2,k=1): last step, not done -> obs row (t=3,k=1) = flat row 7.
        assert_eq!(&b.next_obs[5 * d..6 * d], &r.obs[7 * d..8 * d]);
        assert_eq!(
            b.segments,
            vec![Segment { actor: "actor-0".into(), t: 3, k: 2, start: 0, version: r.policy_version }]
        );
        assert_eq!(b.total_lag, 0);
    }

    #[test]
    fn chunks_are_concatenated_in_order() {
        let mut r2 = sample();
        r2.actor_id = "actor-1".into();
        r2.policy_version = 5;
        let b = Batch::assemble(&[sample(), r2], 7);
        assert_eq!(b.len(), 12);
        assert_eq!(b.segments[1].start, 6);
        assert_eq!(b.total_lag, 2);
    }
}
