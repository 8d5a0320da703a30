//! A deterministic, structure-aware mutational fuzzer for [`decode_any`], seeded from the golden
//! messages (`tests/golden/*/*.bin`), so it covers every message kind that has a golden file.
//!
//! Case `i` of seed `s` is a pure function of `(s, i)` and the corpus: any case can be rebuilt
//! alone, and `actor-py/valex/protocol/fuzz.py` builds the very same bytes, so both decoders can
//! be run on identical inputs and must give the same outcome (the two digests agree). A case
//! takes one corpus message and applies one to three [`MUTATORS`].
//!
//! Findings: a panic, or an accepted input that does not re-encode to itself. Each is reported
//! with its case number. Every refusal is a [`ProtocolError`] counted by its reason.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use crate::{decode_any, ProtocolError, HEADER_LEN};

/// Mutator names, in the order the case generator numbers them (the Python mirror's order).
pub const MUTATORS: [&str; 12] = [
    "bit_flip",
    "byte_set",
    "truncate",
    "extend",
    "length_field",
    "u32_field",
    "float_poison",
    "splice",
    "delete_range",
    "duplicate_range",
    "header",
    "random",
];

/// SplitMix64: tiny, fast, and the same in Python with a 64-bit mask.
pub struct Rng(u64);

impl Rng {
    /// The generator of case `case` under `seed`: independent of every other case.
    pub fn for_case(seed: u64, case: u64) -> Rng {
        Rng(seed ^ case.wrapping_mul(0xD1B5_4A32_D192_ED03))
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform-enough in `0..n`; `n` ≥ 1.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    fn byte(&mut self) -> u8 {
        self.next_u64() as u8
    }
}

/// The corpus: every `*.bin` under each directory, directories in the given order, files by name.
pub fn load_corpus(dirs: &[&Path]) -> std::io::Result<Vec<Vec<u8>>> {
    let mut corpus = Vec::new();
    for dir in dirs {
        let mut files: Vec<_> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "bin"))
            .collect();
        files.sort();
        for f in files {
            corpus.push(std::fs::read(f)?);
        }
    }
    Ok(corpus)
}

fn u64_at(b: &[u8], i: usize) -> u64 {
    u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"))
}

/// Builds case `case`: its bytes and the mutators applied, in order.
pub fn case(corpus: &[Vec<u8>], seed: u64, case: u64) -> (Vec<u8>, Vec<usize>) {
    let mut rng = Rng::for_case(seed, case);
    let mut b = corpus[rng.below(corpus.len())].clone();
    let rounds = 1 + rng.below(3);
    let mut applied = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        let m = rng.below(MUTATORS.len());
        mutate(m, &mut b, corpus, &mut rng);
        applied.push(m);
    }
    (b, applied)
}

fn mutate(m: usize, b: &mut Vec<u8>, corpus: &[Vec<u8>], rng: &mut Rng) {
    let len = b.len();
    match m {
        0 => {
            for _ in 0..1 + rng.below(8) {
                if !b.is_empty() {
                    let i = rng.below(b.len());
                    b[i] ^= 1 << rng.below(8);
                }
            }
        }
        1 => {
            for _ in 0..1 + rng.below(4) {
                if !b.is_empty() {
                    let i = rng.below(b.len());
                    b[i] = match rng.below(6) {
                        5 => rng.byte(),
                        c => [0x00, 0x01, 0x7f, 0x80, 0xff][c],
                    };
                }
            }
        }
        2 if len > 0 => b.truncate(rng.below(len)),
        3 => {
            for _ in 0..1 + rng.below(32) {
                let x = rng.byte();
                b.push(x);
            }
        }
        4 => {
            // Plausible u64 length prefixes: values no larger than the message.
            let spots: Vec<usize> =
                (HEADER_LEN..len.saturating_sub(7)).filter(|&i| u64_at(b, i) <= len as u64).collect();
            if !spots.is_empty() {
                let i = spots[rng.below(spots.len())];
                let v = u64_at(b, i);
                let new = match rng.below(8) {
                    0 => 0,
                    1 => v.wrapping_add(1),
                    2 => v.wrapping_sub(1),
                    3 => v.wrapping_mul(2),
                    4 => u64::MAX,
                    5 => 1 << 32,
                    6 => (1 << 62) | (rng.next_u64() >> 2),
                    _ => (len - i) as u64,
                };
                b[i..i + 8].copy_from_slice(&new.to_le_bytes());
            }
        }
        5 if len >= 4 => {
            let i = rng.below(len - 3);
            let v: u32 = match rng.below(7) {
                6 => rng.next_u64() as u32,
                c => [0, 1, 2, 0xFFFF_FFFF, 0x8000_0000, 0x0001_0000][c],
            };
            b[i..i + 4].copy_from_slice(&v.to_le_bytes());
        }
        6 if len >= 4 => {
            let c = rng.below(7);
            if c == 6 && len >= 8 {
                let i = rng.below(len - 7);
                b[i..i + 8].copy_from_slice(&f64::NAN.to_bits().to_le_bytes());
            } else if c < 6 {
                let i = rng.below(len - 3);
                let bits: u32 = [0x7fc0_0000, 0x7f80_0000, 0xff80_0000, 0x8000_0000, 0x0000_0001, 0x7f7f_ffff][c];
                b[i..i + 4].copy_from_slice(&bits.to_le_bytes());
            }
        }
        7 => {
            let other = &corpus[rng.below(corpus.len())];
            let cut = rng.below(len + 1);
            let from = rng.below(other.len() + 1);
            b.truncate(cut);
            b.extend_from_slice(&other[from..]);
        }
        8 if len > 0 => {
            let a = rng.below(len);
            let n = 1 + rng.below((len - a).min(64));
            b.drain(a..a + n);
        }
        9 if len > 0 => {
            let a = rng.below(len);
            let n = 1 + rng.below((len - a).min(64));
            let at = rng.below(len + 1);
            let piece = b[a..a + n].to_vec();
            b.splice(at..at, piece);
        }
        10 if len >= HEADER_LEN => match rng.below(3) {
            0 => {
                let v = rng.below(4) as u16;
                b[4..6].copy_from_slice(&v.to_le_bytes());
            }
            1 => {
                let k = rng.below(10) as u16;
                b[6..8].copy_from_slice(&k.to_le_bytes());
            }
            _ => {
                let i = rng.below(4);
                b[i] = rng.byte();
            }
        },
        11 => {
            let keep_header = rng.below(2) == 0 && len >= HEADER_LEN;
            let n = rng.below(512);
            let mut fresh = if keep_header { b[..HEADER_LEN].to_vec() } else { Vec::new() };
            for _ in 0..n {
                let x = rng.byte();
                fresh.push(x);
            }
            *b = fresh;
        }
        _ => {} // a mutator that needs more bytes than there are leaves the input as it is
    }
}

/// What [`decode_any`] gave on one input: `"ok"`, a [`ProtocolError::reason`], or a finding.
pub fn outcome(bytes: &[u8]) -> &'static str {
    outcome_of(|b| decode_any(b).map(|m| m.encode() == b), bytes)
}

/// The outcome of `decode` (Ok(re-encodes to the input)) on one input, a panic caught.
pub fn outcome_of(decode: impl Fn(&[u8]) -> Result<bool, ProtocolError>, bytes: &[u8]) -> &'static str {
    match catch_unwind(AssertUnwindSafe(|| decode(bytes))) {
        Ok(Ok(true)) => "ok",
        Ok(Ok(false)) => "noncanonical",
        Ok(Err(e)) => ProtocolError::reason(&e),
        Err(_) => "panic",
    }
}

/// Outcomes that are bugs.
pub const FINDINGS: [&str; 2] = ["panic", "noncanonical"];

/// Folds one outcome into the campaign digest (FNV-1a of the outcome name, combined per case), so
/// two decoders that agree on every case have equal digests.
pub fn fold(digest: u64, outcome: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &c in outcome.as_bytes() {
        h = (h ^ c as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    (digest ^ h).wrapping_mul(0x0000_0100_0000_01b3)
}

/// A campaign's tallies.
#[derive(Debug, Default, Clone)]
pub struct Report {
    pub cases: u64,
    pub by_outcome: BTreeMap<&'static str, u64>,
    pub by_mutator: BTreeMap<&'static str, u64>,
    pub digest: u64,
    /// `(case, outcome)` of every finding (at most the first 100).
    pub findings: Vec<(u64, &'static str)>,
}

/// Runs cases `start..end` of `seed` through [`outcome`], calling `each` after every case (a
/// watchdog, a timer).
pub fn run(corpus: &[Vec<u8>], seed: u64, cases: std::ops::Range<u64>, mut each: impl FnMut(u64, &[u8])) -> Report {
    let mut r = Report::default();
    for i in cases {
        let (bytes, applied) = case(corpus, seed, i);
        let o = outcome(&bytes);
        each(i, &bytes);
        r.cases += 1;
        *r.by_outcome.entry(o).or_default() += 1;
        for m in applied {
            *r.by_mutator.entry(MUTATORS[m]).or_default() += 1;
        }
        r.digest = fold(r.digest, o);
        if FINDINGS.contains(&o) && r.findings.len() < 100 {
            r.findings.push((i, o));
        }
    }
    r
}
