//! Runs the deterministic fuzzer (`valex_protocol::fuzz`) over `decode_any` and prints one JSON
//! report: outcomes by reason, mutators used, findings, the digest to compare with the Python
//! decoder's run (`python -m valex.protocol.fuzz`), the slowest case and the largest heap peak of
//! one case. bench/ops/fuzz.py runs both for the recorded campaign.
//!
//!     cargo run --release -p valex-protocol --example fuzz -- --cases 10000000 [--seed 1] [--start 0]
//!     cargo run --release -p valex-protocol --example fuzz -- --show 123   # one case: mutators, outcome, bytes
//!
//! A case stuck for 10 s aborts the run, naming it (a hang).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use valex_protocol::fuzz;

/// Counts live heap bytes and their peak, so the report can say how much one decode allocates.
struct Counting;
static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let now = LIVE.fetch_add(l.size(), Ordering::Relaxed) + l.size();
        PEAK.fetch_max(now, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size(), Ordering::Relaxed);
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let now = LIVE.fetch_add(n, Ordering::Relaxed) + n;
        PEAK.fetch_max(now, Ordering::Relaxed);
        LIVE.fetch_sub(l.size(), Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn arg(name: &str) -> Option<u64> {
    let args: Vec<String> = std::env::args().collect();
    let i = args.iter().position(|a| a == name)?;
    let v = args.get(i + 1).unwrap_or_else(|| panic!("{name} needs a value"));
    Some(v.parse().unwrap_or_else(|_| panic!("{name} {v}: not a number")))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let golden = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden");
    let dirs = [golden.join("rust"), golden.join("py")];
    let corpus = fuzz::load_corpus(&dirs.iter().map(|d| d.as_path()).collect::<Vec<_>>())?;
    let seed = arg("--seed").unwrap_or(1);
    if let Some(i) = arg("--show") {
        let (bytes, applied) = fuzz::case(&corpus, seed, i);
        let names: Vec<&str> = applied.iter().map(|&m| fuzz::MUTATORS[m]).collect();
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        println!("{}", serde_json::json!({"case": i, "mutators": names, "outcome": fuzz::outcome(&bytes), "hex": hex}));
        return Ok(());
    }
    let start = arg("--start").unwrap_or(0);
    let cases = arg("--cases").unwrap_or(1_000_000);

    // Watchdog: the case counter must move at least once in 10 s.
    let progress = Arc::new(AtomicU64::new(start));
    std::thread::spawn({
        let progress = progress.clone();
        move || {
            let mut last = u64::MAX;
            loop {
                std::thread::sleep(Duration::from_secs(10));
                let now = progress.load(Ordering::Relaxed);
                if now == last {
                    eprintln!("hang: case {now} (seed {seed}) has run for over 10 s");
                    std::process::abort();
                }
                last = now;
            }
        }
    });

    let (mut slowest, mut slowest_case) = (Duration::ZERO, 0);
    let (mut max_alloc, mut max_alloc_case, mut max_alloc_len) = (0usize, 0u64, 0usize);
    let mut case_start = Instant::now();
    let started = Instant::now();
    // Heap peak of one case above what is live after it (the case's bytes): the decoder's
    // allocations plus the generator's few temporaries, an upper bound on what decoding took.
    let report = fuzz::run(&corpus, seed, start..start + cases, |i, bytes| {
        let took = case_start.elapsed();
        if took > slowest {
            (slowest, slowest_case) = (took, i);
        }
        let peak = PEAK.swap(0, Ordering::Relaxed).saturating_sub(LIVE.load(Ordering::Relaxed));
        if peak > max_alloc {
            (max_alloc, max_alloc_case, max_alloc_len) = (peak, i, bytes.len());
        }
        progress.store(i + 1, Ordering::Relaxed);
        PEAK.store(LIVE.load(Ordering::Relaxed), Ordering::Relaxed);
        case_start = Instant::now();
    });
    let seconds = started.elapsed().as_secs_f64();
    let findings: Vec<_> = report.findings.iter().map(|(i, o)| serde_json::json!({"case": i, "outcome": o})).collect();
    println!(
        "{}",
        serde_json::json!({
            "decoder": "rust", "seed": seed, "start": start, "cases": report.cases, "corpus_files": corpus.len(),
            "seconds": seconds, "inputs_per_s": report.cases as f64 / seconds,
            "by_outcome": report.by_outcome, "by_mutator": report.by_mutator,
            "findings": findings, "crashes": report.by_outcome.iter().filter(|(o, _)| fuzz::FINDINGS.contains(o)).map(|(_, n)| n).sum::<u64>(),
            "digest": format!("{:016x}", report.digest),
            "slowest_case": {"case": slowest_case, "us": slowest.as_secs_f64() * 1e6},
            "max_case_heap_peak": {"case": max_alloc_case, "bytes": max_alloc, "input_bytes": max_alloc_len},
        })
    );
    Ok(())
}
