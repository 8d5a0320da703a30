//! What a run reports: one JSON object per iteration in `metrics.jsonl` and the same scalars in
//! TensorBoard event files.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::{Context, Result};
use serde_json::{json, Map, Value};
use tensorboard_rs::summary_writer::SummaryWriter;
use valex_protocol::Rollout;

pub struct MetricsWriter {
    jsonl: BufWriter<File>,
    /// `batches.jsonl`: which chunks each iteration trained on, so a run can be audited (every
    /// step counted once, no chunk trained twice) after faults and resumes.
    batches: BufWriter<File>,
    tb: SummaryWriter,
}

impl MetricsWriter {
    /// Appends to an existing `metrics.jsonl` (resume) or starts one.
    pub fn open(run_dir: &Path) -> Result<MetricsWriter> {
        let append = |file: &str| {
            let path = run_dir.join(file);
            OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .with_context(|| format!("opening {}", path.display()))
        };
        let (jsonl, batches) = (append("metrics.jsonl")?, append("batches.jsonl")?);
        let tb_dir = run_dir.join("tensorboard");
        std::fs::create_dir_all(&tb_dir).with_context(|| format!("creating {}", tb_dir.display()))?;
        Ok(MetricsWriter {
            jsonl: BufWriter::new(jsonl),
            batches: BufWriter::new(batches),
            tb: SummaryWriter::new(&tb_dir),
        })
    }

    /// Appends one `batches.jsonl` line: the iteration, the version trained, and its chunks
    /// ([`trained_chunks`]).
    pub fn record_batch(&mut self, iteration: u64, version: u64, chunks: Vec<Value>) -> Result<()> {
        serde_json::to_writer(
            &mut self.batches,
            &json!({"iteration": iteration, "policy_version": version, "chunks": chunks}),
        )?;
        self.batches.write_all(b"\n")?;
        self.batches.flush().context("writing batches.jsonl")
    }

    /// Writes one row; every finite number except the step counters also goes to TensorBoard
    /// under its key (with `/` grouping kept), at `global_step`.
    pub fn record(&mut self, row: &Map<String, Value>) -> Result<()> {
        serde_json::to_writer(&mut self.jsonl, row)?;
        self.jsonl.write_all(b"\n")?;
        self.jsonl.flush().context("writing metrics.jsonl")?;
        let step = row.get("global_step").and_then(Value::as_u64).unwrap_or(0) as usize;
        for (k, v) in row {
            if k == "global_step" || k == "iteration" {
                continue;
            }
            if let Some(x) = v.as_f64().filter(|x| x.is_finite()) {
                self.tb.add_scalar(k, x as f32, step);
            }
        }
        self.tb.flush();
        Ok(())
    }
}

/// Per chunk of a batch, in batch order: its actor, chunk_seq, policy version and steps (T × K).
pub fn trained_chunks(chunks: &[Rollout]) -> Vec<Value> {
    chunks
        .iter()
        .map(|r| json!({"actor": r.actor_id, "seq": r.chunk_seq, "version": r.policy_version, "steps": r.t as u64 * r.k as u64}))
        .collect()
}

/// On resume: drops the rows of `file` (`metrics.jsonl`, `batches.jsonl`, `snapshots.jsonl`,
/// `visits.jsonl`) written after the checkpoint being resumed from, so the file holds each
/// iteration once. Written to a temporary file and renamed.
pub fn truncate_after(run_dir: &Path, file: &str, iteration: u64) -> Result<()> {
    let path = run_dir.join(file);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(()) };
    let kept: Vec<&str> = text
        .lines()
        .filter(|line| {
            serde_json::from_str::<Value>(line)
                .ok()
                .and_then(|v| v.get("iteration").and_then(Value::as_u64))
                .is_some_and(|it| it <= iteration)
        })
        .collect();
    let tmp = run_dir.join(format!(".{file}.tmp"));
    std::fs::write(&tmp, kept.iter().map(|l| format!("{l}\n")).collect::<String>())?;
    std::fs::rename(&tmp, &path).with_context(|| format!("rewriting {}", path.display()))?;
    Ok(())
}
