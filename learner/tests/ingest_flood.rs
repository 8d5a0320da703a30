//! A flood through a real zenoh link into the learner's ingest, never drained (as during a long
//! update): the queue stays within its budget, every message is accounted for (queued, evicted
//! or refused, by reason), and a quiet actor's chunk survives the flooder's.

use std::sync::Arc;
use std::time::{Duration, Instant};

use valex_learner::config::TransportConfig;
use valex_learner::net::counters::Counters;
use valex_learner::net::ingest::{self, Event};
use valex_learner::net::transport;
use valex_protocol::{encode, golden, keys, AnyMessage, Hello, Rollout};

fn sample<T>(pick: fn(&AnyMessage) -> Option<&T>) -> T
where
    T: Clone,
{
    golden::samples().iter().find_map(|(_, m)| pick(m)).expect("golden sample").clone()
}

/// A golden chunk made `t` steps long (about 40 bytes per step), sent as `actor`.
fn chunk(actor: &str, t: u32) -> Rollout {
    let mut r = sample(|m| if let AnyMessage::Rollout(r) = m { Some(r) } else { None });
    let (k, d, a) = (r.k as usize, r.obs_dim as usize, r.act_dim as usize);
    let n = t as usize * k;
    r.actor_id = actor.into();
    r.policy_version = 0;
    r.t = t;
    r.obs = vec![0.5; (n + k) * d];
    r.actions = vec![0.1; n * a];
    for v in [&mut r.behavior_logp, &mut r.kl, &mut r.rewards] {
        *v = vec![0.0; n];
    }
    for v in [&mut r.selected, &mut r.terminated, &mut r.truncated] {
        *v = vec![0; n];
    }
    r.final_obs.clear();
    r
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_is_bounded_counted_and_spares_a_quiet_actor() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let router =
        TransportConfig { mode: "router".into(), listen: vec![endpoint.clone()], connect: vec![], zenoh_config: None };
    let learner = transport::open(&router).await.unwrap();
    let counters = Arc::new(Counters::default());
    let budget = 2 << 20;
    let run = "flood-test";
    let ingest = ingest::start(&learner, run, counters.clone(), budget).await.unwrap();

    let client = TransportConfig { mode: "client".into(), listen: vec![], connect: vec![endpoint], zenoh_config: None };
    let actors = transport::open(&client).await.unwrap();
    let hello = sample(|m| if let AnyMessage::Hello(h) = m { Some(h) } else { None });
    let put = |key: String, bytes: Vec<u8>| {
        let actors = actors.clone();
        async move { transport::reliable_publisher(&actors, key).await.unwrap().put(bytes).await.unwrap() }
    };
    let (floods, garbage) = (200u64, 50u64);
    put(keys::hello(run, "flood"), encode(&Hello { actor_id: "flood".into(), ..hello.clone() })).await;
    let flood = encode(&chunk("flood", 2_500));
    assert!(flood.len() > 90_000, "{} bytes", flood.len());
    let flood_pub = transport::reliable_publisher(&actors, keys::rollout(run, "flood")).await.unwrap();
    for i in 0..floods {
        flood_pub.put(flood.clone()).await.unwrap();
        if i == floods / 2 {
            put(keys::hello(run, "quiet"), encode(&Hello { actor_id: "quiet".into(), ..hello.clone() })).await;
            put(keys::rollout(run, "quiet"), encode(&chunk("quiet", 2_500))).await;
        }
        if i < garbage {
            flood_pub.put(vec![0xAB; 1000]).await.unwrap();
        }
    }

    // Wait until every message is accounted for: 2 Hellos, 201 chunks, and for each of the 50
    // refused ones an Event::Refused in its sender's lane (the run counts them per actor).
    let queued = 2 + floods + 1 + garbage;
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let s = ingest.queue.stats();
        if s.items + s.evicted == queued && Counters::get(&counters.invalid) == garbage {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "not all messages arrived: {s:?}, {} invalid",
            Counters::get(&counters.invalid)
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let s = ingest.queue.stats();
    assert!(s.peak_cost <= budget, "queue held {} bytes, budget {budget}", s.peak_cost);
    assert!(s.evicted >= floods - budget / flood.len() as u64, "{s:?}");
    assert_eq!(counters.invalid_by_reason.lock().unwrap().get("bad_magic"), Some(&garbage));

    let mut quiet = Vec::new();
    while let Some(e) = ingest.queue.try_pop() {
        match e {
            Event::Hello(h) if h.actor_id == "quiet" => quiet.push("hello"),
            Event::Rollout(r) if r.actor_id == "quiet" => quiet.push("chunk"),
            _ => {}
        }
    }
    assert_eq!(quiet, ["hello", "chunk"], "the quiet actor lost a message to the flood");
    let _ = actors.close().await;
    let _ = learner.close().await;
}
