//! Zenoh key expressions. Run and actor names are restricted to `[A-Za-z0-9_.-]` so a name can
//! never inject a wildcard (`*`, `**`, `$*`) or an extra chunk (`/`).

use crate::ProtocolError;

/// Checks a run or actor name for use as one key-expression chunk.
pub fn check_name(what: &'static str, name: &str) -> Result<(), ProtocolError> {
    let ok = !name.is_empty()
        && name.len() <= 128
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
        // A run's name is also its folder under runs/: `.` and `..` would be runs/ or the
        // working directory itself.
        && name != "."
        && name != "..";
    if ok {
        Ok(())
    } else {
        Err(ProtocolError::Invalid {
            field: what,
            reason: format!("{name:?} must be 1-128 characters of A-Z a-z 0-9 _ - ., and not . or .."),
        })
    }
}

pub fn hello(run: &str, actor: &str) -> String {
    format!("valex/{run}/hello/{actor}")
}
pub fn rollout(run: &str, actor: &str) -> String {
    format!("valex/{run}/rollout/{actor}")
}
pub fn episode(run: &str, actor: &str) -> String {
    format!("valex/{run}/episode/{actor}")
}
pub fn alive(run: &str, actor: &str) -> String {
    format!("valex/{run}/alive/{actor}")
}
/// The learner's liveliness token: actors refetch weights when it comes back after going away.
pub fn learner(run: &str) -> String {
    format!("valex/{run}/learner")
}
pub fn weights(run: &str) -> String {
    format!("valex/{run}/weights")
}
pub fn control(run: &str) -> String {
    format!("valex/{run}/control")
}
/// Every actor's key under one stream, for the learner's subscribers: `valex/<run>/<stream>/*`.
pub fn all(run: &str, stream: &str) -> String {
    format!("valex/{run}/{stream}/*")
}
/// The last chunk of a per-actor key: the actor id.
pub fn actor_of(key: &str) -> Option<&str> {
    key.rsplit('/').next().filter(|s| !s.is_empty())
}
/// Environment-server endpoints of one client:
/// `valex/<run>/env/<name>/client/<client>/{spec,reset,step,close}`. Each client has a subtree of
/// its own, so the ACL can give a certificate only its own (`deploy/zenoh/make-config.py`) and the
/// server ties a session to the client whose keys opened it.
pub fn env(run: &str, name: &str, client: &str, op: &str) -> String {
    format!("valex/{run}/env/{name}/client/{client}/{op}")
}
/// A session's fast-path keys, in its client's subtree:
/// `valex/<run>/env/<name>/client/<client>/{act,obs}/<session as 16 hex digits>`.
pub fn env_session(run: &str, name: &str, client: &str, way: &str, session: u64) -> String {
    format!("valex/{run}/env/{name}/client/{client}/{way}/{session:016x}")
}
/// The env server's liveliness token: a client sees it go when the server stops or dies.
pub fn env_alive(run: &str, name: &str) -> String {
    format!("valex/{run}/env/{name}/alive")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_cannot_inject_wildcards() {
        for bad in ["", "a/b", "*", "**", "$*", "a b", "é", ".", "..", &"x".repeat(129)] {
            assert!(check_name("run", bad).is_err(), "{bad:?} accepted");
        }
        for good in ["run-1", "hopper_m1.s0", "A", "...", ".a"] {
            assert!(check_name("run", good).is_ok());
        }
    }

    #[test]
    fn keys_have_the_documented_shape() {
        assert_eq!(rollout("r", "a0"), "valex/r/rollout/a0");
        assert_eq!(weights("r"), "valex/r/weights");
        assert_eq!(learner("r"), "valex/r/learner");
        assert_eq!(all("r", "hello"), "valex/r/hello/*");
        assert_eq!(actor_of("valex/r/rollout/a0"), Some("a0"));
        assert_eq!(env("r", "hopper", "me", "step"), "valex/r/env/hopper/client/me/step");
        assert_eq!(env_session("r", "hopper", "me", "act", 0xab), "valex/r/env/hopper/client/me/act/00000000000000ab");
        assert_eq!(env_alive("r", "hopper"), "valex/r/env/hopper/alive");
    }
}
