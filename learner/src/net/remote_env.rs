//! Client of `valex serve-env` (docs/design.md §4 "Environment server"): one session of K served
//! envs, opened, reset and closed by queries on `valex/<run>/env/<name>/{spec,reset,close}` and
//! stepped on the fast path, a publication each way on the session's `act` and `obs` keys. The
//! server's liveliness token going away fails a waiting step at once. Transport and codec only;
//! what to do with the observations is the caller's business.

use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use valex_protocol::{decode, encode, keys, EnvReply, EnvRequest, EnvSpec};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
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
    /// This client's key subtree (`keys::env`): the server answers a session only there.
    me: String,
    timeout: Duration,
}

/// The fast path of one session: its step publisher, the subscriber its answers come to, and the
/// server's liveliness.
struct Fast {
    act: Publisher<'static>,
    obs: Subscriber<FifoChannelHandler<Sample>>,
    alive: Subscriber<FifoChannelHandler<Sample>>,
    seq: u64,
    /// The server's token went: every later step fails at once.
    gone: bool,
}

/// An open session. One left unclosed is closed by the server after its idle timeout.
pub struct RemoteEnv {
    client: Client,
    fast: Fast,
    pub spec: EnvSpec,
}

fn zerr(what: String) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    move |e| anyhow!("{what}: {e}")
}

impl RemoteEnv {
    /// Opens a session of `num_envs` envs (0: the server's default) on the env served as `name`,
    /// as client `me` (its key subtree; behind the ACL, its certificate's CN).
    pub async fn open(
        session: Session,
        run: &str,
        name: &str,
        me: &str,
        num_envs: u32,
        timeout: Duration,
    ) -> Result<Self> {
        keys::check_name("run", run)?;
        keys::check_name("name", name)?;
        keys::check_name("client", me)?;
        let alive_key = keys::env_alive(run, name);
        let alive = session
            .liveliness()
            .declare_subscriber(&alive_key)
            .history(true)
            .await
            .map_err(zerr(format!("watching {alive_key}")))?;
        let client = Client { session, run: run.into(), name: name.into(), me: me.into(), timeout };
        let spec = match client.call("spec", &EnvRequest::Open { client: me.into(), num_envs }).await? {
            EnvReply::Spec(spec) => spec,
            other => bail!("{} answered {other:?} to Open", client.key("spec")),
        };
        // Declared before the first step: the reset's round trip carries the declarations along.
        let (act_key, obs_key) = (client.session_key("act", spec.session), client.session_key("obs", spec.session));
        let obs =
            client.session.declare_subscriber(&obs_key).await.map_err(zerr(format!("subscribing to {obs_key}")))?;
        let act = client
            .session
            .declare_publisher(act_key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .await
            .map_err(zerr(format!("declaring publisher {act_key}")))?;
        Ok(RemoteEnv { client, fast: Fast { act, obs, alive, seq: 0, gone: false }, spec })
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
        keys::env(&self.run, &self.name, &self.me, op)
    }

    fn session_key(&self, way: &str, session: u64) -> String {
        keys::env_session(&self.run, &self.name, &self.me, way, session)
    }

    fn gone(&self) -> anyhow::Error {
        anyhow!(
            "env server {:?} went away (stopped, restarted or unreachable): the session and its envs are gone",
            self.name
        )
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

    /// Steps every env with its row of `actions` `(K, action size)`, on the fast path.
    pub async fn step(&mut self, actions: &[f64]) -> Result<Step> {
        if actions.len() != self.num_envs() * self.action_size() {
            bail!("{} action values for {} envs of {} each", actions.len(), self.num_envs(), self.action_size());
        }
        let fast = &mut self.fast;
        if fast.gone {
            return Err(self.client.gone());
        }
        while fast.obs.try_recv().ok().flatten().is_some() {} // answers to steps that timed out
        fast.seq += 1;
        let request = EnvRequest::Act {
            session: self.spec.session,
            seq: fast.seq,
            reset: vec![],
            autoreset: false,
            actions: actions.to_vec(),
        };
        let key = self.client.session_key("obs", self.spec.session);
        fast.act.put(encode(&request)).await.map_err(zerr(format!("publishing a step for {key}")))?;
        let deadline = tokio::time::Instant::now() + self.client.timeout;
        let reply = loop {
            let sample = tokio::select! {
                s = fast.obs.recv_async() => s.map_err(|e| anyhow!("{key}: {e}"))?,
                Ok(s) = fast.alive.recv_async() => {
                    if s.kind() == SampleKind::Delete {
                        fast.gone = true;
                        return Err(self.client.gone());
                    }
                    continue;
                }
                _ = tokio::time::sleep_until(deadline) => bail!(
                    "no reply from env server {:?} on {key} within {:?} (is `valex serve-env --name {}` still running?)",
                    self.client.name, self.client.timeout, self.client.name
                ),
            };
            match decode::<EnvReply>(&sample.payload().to_bytes())
                .with_context(|| format!("undecodable reply on {key}"))?
            {
                EnvReply::Error { code, message } => {
                    bail!("env server {:?} refused the request: {code:?}: {message}", self.client.name)
                }
                EnvReply::Acted { seq, .. } if seq != fast.seq => continue, // a late answer
                other => break other,
            }
        };
        match reply {
            EnvReply::Acted { num_envs, obs_size, obs, rewards, terminated, truncated, infos, .. } => {
                self.check(num_envs, obs_size)?;
                Ok(Step {
                    obs,
                    rewards,
                    terminated: terminated.iter().map(|&f| f == 1).collect(),
                    truncated: truncated.iter().map(|&f| f == 1).collect(),
                    infos,
                })
            }
            other => bail!("{key} answered {other:?} to Act"),
        }
    }

    /// Closes the session and its envs on the server.
    pub async fn close(self) -> Result<()> {
        let Fast { act, obs, alive, .. } = self.fast;
        for undeclared in [act.undeclare().await, obs.undeclare().await, alive.undeclare().await] {
            undeclared.map_err(zerr("undeclaring the fast path".into()))?;
        }
        match self.client.call("close", &EnvRequest::Close { session: self.spec.session }).await? {
            EnvReply::Closed => Ok(()),
            other => bail!("{} answered {other:?} to Close", self.client.key("close")),
        }
    }
}
