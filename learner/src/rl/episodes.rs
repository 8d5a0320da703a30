//! What an evaluation reports of its episodes.

use serde::Serialize;

/// Returns and lengths of deterministic episodes and their statistics: what every evaluation
/// reports (this one, and the learner's own at the end of training).
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeSummary {
    pub episodes: usize,
    pub returns: Vec<f64>,
    pub lengths: Vec<u32>,
    pub mean: f64,
    /// Population standard deviation of the returns.
    pub std: f64,
    /// Share of successes among the episodes whose env reports `is_success`; `None` if none does.
    pub success_rate: Option<f64>,
}

impl EpisodeSummary {
    pub fn new(
        returns: Vec<f64>,
        lengths: Vec<u32>,
        successes: impl IntoIterator<Item = Option<bool>>,
    ) -> EpisodeSummary {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        let reported: Vec<bool> = successes.into_iter().flatten().collect();
        let success_rate =
            (!reported.is_empty()).then(|| reported.iter().filter(|&&s| s).count() as f64 / reported.len() as f64);
        EpisodeSummary { episodes: returns.len(), returns, lengths, mean, std, success_rate }
    }
}
