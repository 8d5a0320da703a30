//! Which arriving chunks a policy version accepts: the run's spaces, then the policy lag the
//! rollout mode allows. A refusal is counted, never an error: actors may lag or misbehave.

use valex_protocol::Rollout;

use crate::config::Mode;
use crate::net::counters::Counters;

/// What to do with an arriving chunk, given the learner's current policy version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    Accept,
    /// Made by a version too old for this mode (sync: any older one); dropped and counted.
    Stale {
        lag: u64,
    },
    /// Claims a version the learner has not published: a confused or hostile sender.
    Future,
}

pub fn admit(current: u64, chunk_version: u64, mode: Mode, max_policy_lag: u64) -> Admission {
    if chunk_version > current {
        return Admission::Future;
    }
    let lag = current - chunk_version;
    let allowed = match mode {
        Mode::Sync => 0,
        Mode::Async => max_policy_lag,
    };
    if lag > allowed {
        Admission::Stale { lag }
    } else {
        Admission::Accept
    }
}

/// The checks a decoded chunk passes before it may join version `current`'s batch: the run's
/// spaces `(obs_dim, act_dim)`, then [`admit`]. A refusal is counted (`refused`, `stale`).
pub fn admit_chunk(
    counters: &Counters,
    spaces: (usize, usize),
    current: u64,
    r: &Rollout,
    mode: Mode,
    max_policy_lag: u64,
) -> bool {
    if (r.obs_dim as usize, r.act_dim as usize) != spaces {
        Counters::bump(&counters.refused, 1);
        return false;
    }
    match admit(current, r.policy_version, mode, max_policy_lag) {
        Admission::Accept => true,
        Admission::Stale { .. } => {
            Counters::bump(&counters.stale, 1);
            false
        }
        Admission::Future => {
            Counters::bump(&counters.refused, 1);
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sync_accepts_only_the_current_version() {
        assert_eq!(admit(5, 5, Mode::Sync, 3), Admission::Accept);
        assert_eq!(admit(5, 4, Mode::Sync, 3), Admission::Stale { lag: 1 });
        assert_eq!(admit(5, 6, Mode::Sync, 3), Admission::Future);
        assert_eq!(admit(5, 2, Mode::Async, 3), Admission::Accept);
        assert_eq!(admit(5, 1, Mode::Async, 3), Admission::Stale { lag: 4 });
    }
}
