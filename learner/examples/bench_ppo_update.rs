//! Throughput of one PPO minibatch update (policy + value MLPs 17→64→64→{6,1} tanh, loss,
//! backward, global-norm clip, Adam) at given minibatch sizes. Prints one JSON object on
//! stdout; `bench/perf/ppo_update.py` runs it beside the identical PyTorch update.
//!
//! Usage: bench_ppo_update [--mb 64,2048] [--seconds 1.0] [--repeats 5] [--zeroupper on|off|both]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::time::Instant;
use valex_learner::config::PpoConfig;
use valex_learner::method::ppo::{PpoBatch, PpoLearner};
use valex_learner::nn::set_zeroupper;

const OBS: usize = 17;
const ACT: usize = 6;

fn arg<'a>(args: &'a [String], name: &str, default: &'a str) -> &'a str {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).map_or(default, |s| s.as_str())
}

/// Median samples/s over `repeats` timed windows of about `seconds` each.
fn measure(mb: usize, seconds: f64, repeats: usize) -> anyhow::Result<(f64, Vec<f64>)> {
    let mut l = PpoLearner::new(OBS, ACT, PpoConfig::default(), 1)?;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut normal = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.sample::<f32, _>(StandardNormal)).collect() };
    let obs = normal(mb * OBS);
    let actions = normal(mb * ACT);
    let behavior_logp: Vec<f32> = normal(mb).iter().map(|x| x - 8.0).collect();
    let advantages = normal(mb);
    let returns = normal(mb);
    let old_values = normal(mb);
    let batch = PpoBatch {
        obs: &obs,
        actions: &actions,
        behavior_logp: &behavior_logp,
        advantages: &advantages,
        returns: &returns,
        old_values: &old_values,
    };
    // Warm-up sizes every buffer; estimate steps per window.
    let t0 = Instant::now();
    let mut warm = 0usize;
    while t0.elapsed().as_secs_f64() < 0.2 {
        l.minibatch_step(&batch)?;
        warm += 1;
    }
    let steps = ((warm as f64 / 0.2) * seconds).max(3.0) as usize;
    let mut rates = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t = Instant::now();
        for _ in 0..steps {
            l.minibatch_step(&batch)?;
        }
        rates.push((steps * mb) as f64 / t.elapsed().as_secs_f64());
    }
    let mut sorted = rates.clone();
    sorted.sort_by(f64::total_cmp);
    Ok((sorted[sorted.len() / 2], rates))
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mbs: Vec<usize> = arg(&args, "--mb", "64,2048").split(',').map(str::parse).collect::<Result<_, _>>()?;
    let seconds: f64 = arg(&args, "--seconds", "1.0").parse()?;
    let repeats: usize = arg(&args, "--repeats", "5").parse()?;
    let modes: Vec<bool> = match arg(&args, "--zeroupper", "both") {
        "on" => vec![true],
        "off" => vec![false],
        _ => vec![true, false],
    };
    let mut out = serde_json::Map::new();
    for &zu in &modes {
        set_zeroupper(zu);
        for &mb in &mbs {
            let (median, all) = measure(mb, seconds, repeats)?;
            let key = format!("mb{mb}_zeroupper_{}", if zu { "on" } else { "off" });
            out.insert(key, serde_json::json!({"samples_per_s": median, "windows": all}));
        }
    }
    out.insert(
        "avx".into(),
        serde_json::json!(cfg!(target_arch = "x86_64") && std::arch::is_x86_feature_detected!("avx")),
    );
    println!("{}", serde_json::Value::Object(out));
    Ok(())
}
