//! The exported policy (`runs/<name>/policy/`): what [`Algo::export`] writes, and
//! [`ExportedPolicy`], the same read back for deterministic evaluation: πi's (or πe's) mean
//! action of the normalised observation, clipped to the action bounds.
//!
//! The normalisation is computed as the actors compute it (f32 `(x − μ) / sqrt(var + eps)`), not
//! as the learner's [`crate::rl::normalize::ObsNormalizer`] does, so that an evaluation here takes
//! the same actions as `valex eval` in Python up to the MLP's summation order.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use serde::{Deserialize, Serialize};

use super::ppo::ActorCritic;
use super::Algo;
use crate::nn::{load_tensors, Activation, Mlp, MlpWork};

/// Description of an exported policy, read by `valex.exported.load_policy` in Python.
#[derive(Debug, Serialize, Deserialize)]
pub struct ExportMeta {
    pub format: String,
    pub env_id: String,
    pub method: valex_protocol::Method,
    pub lambda: f32,
    pub version: u64,
    pub global_step: u64,
    pub obs_dim: usize,
    /// Where each leaf of a Dict / Tuple observation lies in the flat one (Hello's
    /// `obs_layout`); absent for a Box.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub obs_layout: String,
    pub act_dim: usize,
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
    pub obs_mean: Vec<f64>,
    pub obs_var: Vec<f64>,
    pub obs_eps: f64,
    pub obs_clip: f32,
    /// Activation of each policy layer, first to last (the tensors are `policy.{i}.weight|bias`,
    /// weight shape (out, in), and `policy.log_std`).
    pub activations: Vec<String>,
    /// M2/M3: πe's layer activations; its tensors are in `explore.safetensors`, same names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub explore_activations: Option<Vec<String>>,
}

fn activation_names(ac: &ActorCritic) -> Vec<String> {
    ac.policy_layers().iter().map(|l| l.activation.name().to_string()).collect()
}

pub const EXPORT_FORMAT: &str = "valex-policy-v1";

impl Algo {
    /// The exported policy's files: `exploit.safetensors` (πi and its value net), for M2/M3
    /// also `explore.safetensors` (πe and its value net), and `policy.json` ([`ExportMeta`]).
    pub fn export(&self, version: u64, global_step: u64) -> Result<Vec<(&'static str, Vec<u8>)>> {
        let rms = &self.norm.obs.rms;
        let meta = ExportMeta {
            format: EXPORT_FORMAT.into(),
            env_id: self.spaces.env_id.clone(),
            method: self.method,
            lambda: self.choices.lambda,
            version,
            global_step,
            obs_dim: self.spaces.obs_dim,
            obs_layout: self.spaces.obs_layout.clone(),
            act_dim: self.spaces.act_dim,
            act_low: self.spaces.act_low.clone(),
            act_high: self.spaces.act_high.clone(),
            obs_mean: rms.mean.clone(),
            obs_var: rms.var.clone(),
            obs_eps: self.norm.obs.eps,
            obs_clip: self.norm.obs.clip,
            activations: activation_names(&self.exploit.ac),
            explore_activations: self.explore.as_ref().map(|pe| activation_names(&pe.ac)),
        };
        let mut files = vec![("exploit.safetensors", self.exploit.ac.to_safetensors().context("serialising πi")?)];
        if let Some(pe) = &self.explore {
            files.push(("explore.safetensors", pe.ac.to_safetensors().context("serialising πe")?));
        }
        files.push(("policy.json", serde_json::to_vec_pretty(&meta)?));
        Ok(files)
    }
}

pub struct ExportedPolicy {
    pub dir: PathBuf,
    pub meta: ExportMeta,
    mlp: Mlp,
    mean: Vec<f32>,
    std: Vec<f32>,
    work: MlpWork,
    x: Vec<f32>,
}

impl ExportedPolicy {
    /// Loads `which` (`exploit` = πi or `explore` = πe) from a policy folder.
    pub fn load(dir: &Path, which: &str) -> Result<Self> {
        let meta_path = dir.join("policy.json");
        let text = std::fs::read_to_string(&meta_path).with_context(|| {
            format!("reading {} (is {} a policy folder, runs/<name>/policy?)", meta_path.display(), dir.display())
        })?;
        let meta: ExportMeta =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", meta_path.display()))?;
        if meta.format != EXPORT_FORMAT {
            bail!("{}: format {:?}, this learner reads {EXPORT_FORMAT:?}", meta_path.display(), meta.format);
        }
        let activations = match which {
            "exploit" => meta.activations.clone(),
            "explore" => match &meta.explore_activations {
                Some(a) => a.clone(),
                None => bail!(
                    "{} holds no exploration policy (method {:?}; πe exists for M2 and M3)",
                    dir.display(),
                    meta.method
                ),
            },
            other => bail!("policy {other:?}: choose exploit or explore"),
        };
        let path = dir.join(format!("{which}.safetensors"));
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let mlp = policy_mlp(&bytes, &activations).with_context(|| format!("loading {}", path.display()))?;
        let (d, a) = (meta.obs_dim, meta.act_dim);
        if mlp.in_dim() != d
            || mlp.out_dim() != a
            || meta.obs_mean.len() != d
            || meta.obs_var.len() != d
            || meta.act_low.len() != a
            || meta.act_high.len() != a
        {
            bail!("{}: tensors or normaliser do not match obs_dim {d} / act_dim {a} of policy.json", dir.display());
        }
        let eps = meta.obs_eps as f32;
        let mean = meta.obs_mean.iter().map(|&m| m as f32).collect();
        let std = meta.obs_var.iter().map(|&v| (v as f32 + eps).sqrt()).collect();
        Ok(ExportedPolicy { dir: dir.to_path_buf(), meta, mlp, mean, std, work: MlpWork::default(), x: vec![0.0; d] })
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
        let mu = self.mlp.forward(&self.x, 1, &mut self.work)?;
        Ok(mu.iter().zip(&self.meta.act_low).zip(&self.meta.act_high).map(|((&v, &l), &h)| v.clamp(l, h)).collect())
    }
}

/// The policy MLP from its tensors `policy.{i}.weight` (out, in) and `policy.{i}.bias`, one
/// activation per layer as policy.json lists them (the value net and log σ are not needed).
fn policy_mlp(bytes: &[u8], activations: &[String]) -> Result<Mlp> {
    let (tensors, _) = load_tensors(bytes)?;
    let acts = activations
        .iter()
        .map(|a| Activation::from_name(a).with_context(|| format!("unknown activation {a:?}")))
        .collect::<Result<Vec<_>>>()?;
    let Some((&output, hidden)) = acts.split_last() else { bail!("policy.json lists no layers") };
    if hidden.windows(2).any(|w| w[0] != w[1]) {
        bail!("hidden layers with different activations {activations:?}: valex exports one hidden activation");
    }
    let layer = |i: usize, part: &str| {
        let name = format!("policy.{i}.{part}");
        tensors.get(&name).with_context(|| format!("tensor {name} missing"))
    };
    let mut sizes = Vec::with_capacity(acts.len() + 1);
    for i in 0..acts.len() {
        let w = layer(i, "weight")?;
        let [out, inp] = w.shape[..] else { bail!("policy.{i}.weight has shape {:?}, not (out, in)", w.shape) };
        if i == 0 {
            sizes.push(inp);
        } else if sizes[i] != inp {
            bail!("policy.{i}.weight takes {inp} inputs, layer {} gives {}", i - 1, sizes[i]);
        }
        sizes.push(out);
    }
    let mut mlp = Mlp::new(&sizes, hidden.first().copied().unwrap_or(output), output)?;
    for i in 0..acts.len() {
        mlp.set_layer(i, &layer(i, "weight")?.data, &layer(i, "bias")?.data)?;
    }
    Ok(mlp)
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
