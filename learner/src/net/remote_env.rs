//! Client of `valex serve-env` (docs/design.md §4 "Environment server"): one session of K served
//! envs, driven by queries on `valex/<run>/env/<name>/{spec,reset,step,close}`. Transport and
//! codec only; what to do with the observations is the caller's business.

use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use valex_protocol::{decode, encode, keys, EnvReply, EnvRequest, EnvSpec};
use zenoh::Session;

/// Observations and outcome of one step of every env in the session.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// `(K, obs size)`.
    pub obs: Vec<f64>,
    pub rewards: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// Each env's info dict as JSON.
    pub infos: Vec<String>,
}

/// The query side: a request to one key, its one reply decoded.
struct Client {
    session: Session,
    run: String,
    name: String,
    timeout: Duration,
}

/// An open session. One left unclosed is closed by the server after its idle timeout.
pub struct RemoteEnv {
    client: Client,
    pub spec: EnvSpec,
}

impl RemoteEnv {
    /// Opens a session of `num_envs` envs (0: the server's default) on the env served as `name`.
    pub async fn open(session: Session, run: &str, name: &str, num_envs: u32, timeout: Duration) -> Result<Self> {
        keys::check_name("run", run)?;
        keys::check_name("name", name)?;
        let client = Client { session, run: run.into(), name: name.into(), timeout };
        let me = format!("valex-learner (pid {})", std::process::id());
        match client.call("spec", &EnvRequest::Open { client: me, num_envs }).await? {
            EnvReply::Spec(spec) => Ok(RemoteEnv { client, spec }),
            other => bail!("{} answered {other:?} to Open", client.key("spec")),
        }
    }

    pub fn num_envs(&self) -> usize {
        self.spec.num_envs as usize
    }

    pub fn obs_size(&self) -> usize {
        self.spec.observation_space.flat_size() as usize
    }

    pub fn action_size(&self) -> usize {
        self.spec.action_space.flat_size() as usize
    }

    fn check(&self, num_envs: u32, obs_size: u32) -> Result<()> {
        if num_envs != self.spec.num_envs || obs_size as usize != self.obs_size() {
            bail!(
                "reply of {num_envs} x {obs_size} observations; the session has {} x {}",
                self.spec.num_envs,
                self.obs_size()
            );
        }
        Ok(())
    }
}

impl Client {
    fn key(&self, op: &str) -> String {
        keys::env(&self.run, &self.name, op)
    }

    async fn call(&self, op: &str, request: &EnvRequest) -> Result<EnvReply> {
        let key = self.key(op);
        let no_reply = || {
            anyhow!(
                "no reply from env server {:?} on {key} within {:?} (is `valex serve-env --name {}` running and reachable?)",
                self.name, self.timeout, self.name
            )
        };
        let replies = self
            .session
            .get(&key)
            .payload(encode(request))
            .timeout(self.timeout)
            .await
            .map_err(|e| anyhow!("querying {key}: {e}"))?;
        let reply = replies.recv_async().await.map_err(|_| no_reply())?;
        let bytes = match reply.result() {
            Ok(sample) => sample.payload().to_bytes().into_owned(),
            Err(err) => err.payload().to_bytes().into_owned(),
        };
        match decode::<EnvReply>(&bytes).with_context(|| format!("undecodable reply on {key}"))? {
            EnvReply::Error { code, message } => {
                bail!("env server {:?} refused the request: {code:?}: {message}", self.name)
            }
            ok => Ok(ok),
        }
    }
}

impl RemoteEnv {
    /// Observations `(K, obs size)` after resetting the envs (`mask` empty: all); env i gets `seed + i`.
    pub async fn reset(&mut self, seed: Option<u64>, mask: &[bool]) -> Result<Vec<f64>> {
        let mask = mask.iter().map(|&m| m as u8).collect();
        let request = EnvRequest::Reset { session: self.spec.session, seed, mask, options: String::new() };
        match self.client.call("reset", &request).await? {
            EnvReply::Reset { num_envs, obs_size, obs, .. } => {
                self.check(num_envs, obs_size)?;
                Ok(obs)
            }
            other => bail!("{} answered {other:?} to Reset", self.client.key("reset")),
        }
    }

    /// Steps every env with its row of `actions` `(K, action size)`.
    pub async fn step(&mut self, actions: &[f64]) -> Result<Step> {
        if actions.len() != self.num_envs() * self.action_size() {
            bail!("{} action values for {} envs of {} each", actions.len(), self.num_envs(), self.action_size());
        }
        let request = EnvRequest::Step { session: self.spec.session, actions: actions.to_vec() };
        match self.client.call("step", &request).await? {
            EnvReply::Step { num_envs, obs_size, obs, rewards, terminated, truncated, infos } => {
                self.check(num_envs, obs_size)?;
                Ok(Step {
                    obs,
                    rewards,
                    terminated: terminated.iter().map(|&f| f == 1).collect(),
                    truncated: truncated.iter().map(|&f| f == 1).collect(),
                    infos,
                })
            }
            other => bail!("{} answered {other:?} to Step", self.client.key("step")),
        }
    }

    /// Closes the session and its envs on the server.
    pub async fn close(self) -> Result<()> {
        match self.client.call("close", &EnvRequest::Close { session: self.spec.session }).await? {
            EnvReply::Closed => Ok(()),
            other => bail!("{} answered {other:?} to Close", self.client.key("close")),
        }
    }
}
