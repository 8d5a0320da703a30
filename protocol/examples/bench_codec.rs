//! Encode/decode throughput of a ≈64 KB Rollout (Hopper-like: obs 17, act 6, T 150, K 4).
//! Prints one JSON object; `bench/perf/protocol_codec.py` runs it beside the Python codec.

use std::time::Instant;

use valex_protocol::{decode, encode, Rollout};

pub fn rollout() -> Rollout {
    let (t, k, d, a) = (150u32, 4u32, 17u32, 6u32);
    let steps = (t * k) as usize;
    let f = |n: usize, s: f32| (0..n).map(|i| ((i as f32) * 0.37 + s).sin()).collect::<Vec<f32>>();
    let mut terminated = vec![0u8; steps];
    let mut truncated = vec![0u8; steps];
    terminated[100] = 1;
    truncated[401] = 1;
    Rollout {
        actor_id: "bench-actor".into(),
        policy_version: 1,
        chunk_seq: 0,
        t,
        k,
        obs_dim: d,
        act_dim: a,
        obs: f(((t + 1) * k * d) as usize, 0.1),
        actions: f(steps * a as usize, 0.2),
        behavior_logp: f(steps, 0.3),
        selected: vec![0; steps],
        kl: f(steps, 0.4).iter().map(|x| x.abs()).collect(),
        rewards: f(steps, 0.5),
        terminated,
        truncated,
        final_obs: f(2 * d as usize, 0.6),
    }
}

fn time<F: FnMut()>(mut f: F) -> f64 {
    // Warm up, then run for ≥ 1 s and report seconds per call.
    for _ in 0..100 {
        f();
    }
    let start = Instant::now();
    let mut n = 0u64;
    while start.elapsed().as_secs_f64() < 1.0 {
        for _ in 0..100 {
            f();
        }
        n += 100;
    }
    start.elapsed().as_secs_f64() / n as f64
}

fn main() {
    let msg = rollout();
    let bytes = encode(&msg);
    let enc = time(|| {
        std::hint::black_box(encode(std::hint::black_box(&msg)));
    });
    let dec = time(|| {
        std::hint::black_box(decode::<Rollout>(std::hint::black_box(&bytes)).unwrap());
    });
    let mb = bytes.len() as f64 / 1e6;
    println!(
        "{{\"bytes\": {}, \"encode_mbps\": {:.1}, \"decode_mbps\": {:.1}, \"encode_us\": {:.2}, \"decode_us\": {:.2}}}",
        bytes.len(),
        mb / enc,
        mb / dec,
        enc * 1e6,
        dec * 1e6
    );
}
