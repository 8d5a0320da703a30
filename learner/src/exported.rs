//! A policy the learner exported (`runs/<name>/policy/`, written by
//! [`crate::checkpoint::export_policy`]) read back for deterministic evaluation: πi's (or πe's)
//! mean action of the normalised observation, clipped to the action bounds.
//!
//! The normalisation is computed as the actors compute it (f32 `(x − μ) / sqrt(var + eps)`), not
//! as the learner's [`crate::normalize::ObsNormalizer`] does, so that an evaluation here takes
//! the same actions as `valex eval` in Python up to the MLP's summation order.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::checkpoint::{ExportMeta, EXPORT_FORMAT};
use crate::nn::MlpWork;
use crate::ppo::ActorCritic;

pub struct ExportedPolicy {
    pub dir: PathBuf,
    pub meta: ExportMeta,
    ac: ActorCritic,
    mean: Vec<f32>,
    std: Vec<f32>,
    work: MlpWork,
    x: Vec<f32>,
}

impl ExportedPolicy {
    /// Loads `which` (`exploit` = πi or `explore` = πe) from a policy folder.
    pub fn load(dir: &Path, which: &str) -> Result<Self> {
        let meta_path = dir.join("policy.json");
        let text = std::fs::read_to_string(&meta_path)
            .with_context(|| format!("reading {} (is {} a policy folder, runs/<name>/policy?)", meta_path.display(), dir.display()))?;
        let meta: ExportMeta = serde_json::from_str(&text).with_context(|| format!("parsing {}", meta_path.display()))?;
        if meta.format != EXPORT_FORMAT {
            bail!("{}: format {:?}, this learner reads {EXPORT_FORMAT:?}", meta_path.display(), meta.format);
        }
        match which {
            "exploit" => {}
            "explore" if meta.explore_activations.is_some() => {}
            "explore" => bail!("{} holds no exploration policy (method {:?}; πe exists for M2 and M3)", dir.display(), meta.method),
            other => bail!("policy {other:?}: choose exploit or explore"),
        }
        let path = dir.join(format!("{which}.safetensors"));
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let ac = ActorCritic::from_safetensors(&bytes).with_context(|| format!("loading {}", path.display()))?;
        let (d, a) = (meta.obs_dim, meta.act_dim);
        if ac.obs_dim() != d || ac.act_dim() != a || meta.obs_mean.len() != d || meta.obs_var.len() != d
            || meta.act_low.len() != a || meta.act_high.len() != a
        {
            bail!("{}: tensors or normaliser do not match obs_dim {d} / act_dim {a} of policy.json", dir.display());
        }
        let eps = meta.obs_eps as f32;
        let mean = meta.obs_mean.iter().map(|&m| m as f32).collect();
        let std = meta.obs_var.iter().map(|&v| (v as f32 + eps).sqrt()).collect();
        Ok(ExportedPolicy { dir: dir.to_path_buf(), meta, ac, mean, std, work: MlpWork::default(), x: vec![0.0; d] })
    }

    /// The deterministic action for one raw observation, clipped to the bounds.
    pub fn act(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        if obs.len() != self.meta.obs_dim {
            bail!("observation of {} values, the policy takes {}", obs.len(), self.meta.obs_dim);
        }
        let clip = self.meta.obs_clip;
        for (((x, &o), &m), &s) in self.x.iter_mut().zip(obs).zip(&self.mean).zip(&self.std) {
            *x = ((o - m) / s).clamp(-clip, clip);
        }
        let mu = self.ac.policy_mean(&self.x, 1, &mut self.work)?;
        Ok(mu.iter().zip(&self.meta.act_low).zip(&self.meta.act_high).map(|((&v, &l), &h)| v.clamp(l, h)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_folder_names_the_file() {
        let err = ExportedPolicy::load(Path::new("/nonexistent/policy"), "exploit").err().unwrap();
        assert!(format!("{err:#}").contains("/nonexistent/policy/policy.json"), "{err:#}");
    }
}
