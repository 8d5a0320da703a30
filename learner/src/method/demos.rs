//! Expert demonstrations for GAIL (docs/design.md §5 "Demonstrations"): the `.npz` file that
//! `valex record-expert` writes, read with every check a user's mistake needs — a file of
//! another environment, arrays whose shapes disagree, non-finite values — before a single
//! iteration runs.
//!
//! Arrays (little-endian, C order): `obs (N, D) f4`, `actions (N, A) f4` (as the expert emitted
//! them, inside the action bounds), `next_obs (N, D) f4`, `episode_starts (N,) u1`,
//! `returns (E,) f4`, and `metadata`: a `u1` array holding UTF-8 JSON
//! (`format = "valex-demos-v1"`, `env_id`, `source`, `episodes`, …).

use std::path::{Path, PathBuf};

use npyz::npz::NpzArchive;
use serde::Deserialize;

pub const FORMAT: &str = "valex-demos-v1";

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("demonstrations {path}: {msg}")]
    Bad { path: PathBuf, msg: String },
}

/// What the file says about itself.
#[derive(Debug, Clone, Deserialize)]
pub struct DemoMeta {
    pub format: String,
    pub env_id: String,
    #[serde(default)]
    pub source: String,
    #[serde(default)]
    pub episodes: Option<u64>,
    #[serde(default)]
    pub success_rate: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct Demos {
    pub path: PathBuf,
    pub meta: DemoMeta,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `(len, obs_dim)` row-major, raw (un-normalised) observations.
    pub obs: Vec<f32>,
    /// `(len, act_dim)` row-major.
    pub actions: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub episode_starts: Vec<u8>,
    pub returns: Vec<f32>,
}

impl Demos {
    pub fn len(&self) -> usize {
        self.episode_starts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episode_starts.is_empty()
    }

    /// Reads and checks a demonstrations file; `env_id`, when given, must be the file's.
    pub fn load(path: &Path, env_id: Option<&str>) -> Result<Demos, DemoError> {
        let bad = |msg: String| DemoError::Bad { path: path.to_path_buf(), msg };
        let mut npz = NpzArchive::open(path).map_err(|e| bad(format!("cannot open as .npz: {e}")))?;
        let meta_bytes: Vec<u8> = read(&mut npz, "metadata", &bad)?.1;
        let meta: DemoMeta =
            serde_json::from_slice(&meta_bytes).map_err(|e| bad(format!("metadata is not valid JSON: {e}")))?;
        if meta.format != FORMAT {
            return Err(bad(format!("format {:?}, expected {FORMAT:?}", meta.format)));
        }
        if let Some(want) = env_id {
            if meta.env_id != want {
                return Err(bad(format!("recorded on {}, but this run trains {want}", meta.env_id)));
            }
        }
        let (obs_shape, obs) = read::<f32>(&mut npz, "obs", &bad)?;
        let (act_shape, actions) = read::<f32>(&mut npz, "actions", &bad)?;
        let (next_shape, next_obs) = read::<f32>(&mut npz, "next_obs", &bad)?;
        let (starts_shape, episode_starts) = read::<u8>(&mut npz, "episode_starts", &bad)?;
        let (ret_shape, returns) = read::<f32>(&mut npz, "returns", &bad)?;
        let [n, d] = two_d("obs", &obs_shape, &bad)?;
        let [na, a] = two_d("actions", &act_shape, &bad)?;
        if n == 0 || d == 0 || a == 0 {
            return Err(bad(format!("empty arrays: obs {obs_shape:?}, actions {act_shape:?}")));
        }
        if na != n || next_shape != obs_shape || starts_shape != [n as u64] || ret_shape.len() != 1 {
            return Err(bad(format!(
                "shapes disagree: obs {obs_shape:?}, actions {act_shape:?}, next_obs {next_shape:?}, \
                 episode_starts {starts_shape:?}, returns {ret_shape:?}"
            )));
        }
        if episode_starts[0] != 1 {
            return Err(bad("episode_starts[0] must be 1: the first transition starts an episode".into()));
        }
        for (name, x) in [("obs", &obs), ("actions", &actions), ("next_obs", &next_obs), ("returns", &returns)] {
            if let Some(i) = x.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("{name} holds a non-finite value at flat index {i}")));
            }
        }
        Ok(Demos {
            path: path.to_path_buf(),
            meta,
            obs_dim: d,
            act_dim: a,
            obs,
            actions,
            next_obs,
            episode_starts,
            returns,
        })
    }

    /// The run's dimensions must be the file's.
    pub fn check_dims(&self, obs_dim: usize, act_dim: usize) -> Result<(), DemoError> {
        if (self.obs_dim, self.act_dim) != (obs_dim, act_dim) {
            return Err(DemoError::Bad {
                path: self.path.clone(),
                msg: format!(
                    "observations {} and actions {} wide, the environment's are {obs_dim} and {act_dim}",
                    self.obs_dim, self.act_dim
                ),
            });
        }
        Ok(())
    }
}

fn read<T: npyz::Deserialize>(
    npz: &mut NpzArchive<std::io::BufReader<std::fs::File>>,
    name: &str,
    bad: &dyn Fn(String) -> DemoError,
) -> Result<(Vec<u64>, Vec<T>), DemoError> {
    let file = npz
        .by_name(name)
        .map_err(|e| {
            // The reader takes stored members only (no deflate dependency).
            let hint = if e.to_string().to_lowercase().contains("compression") {
                " (write with np.savez, not np.savez_compressed)"
            } else {
                ""
            };
            bad(format!("array {name}: {e}{hint}"))
        })?
        .ok_or_else(|| bad(format!("missing array {name}")))?;
    let shape = file.shape().to_vec();
    if file.order() != npyz::Order::C {
        return Err(bad(format!("array {name} is Fortran-ordered; write it in C order")));
    }
    let dtype = file.dtype();
    let data = file.into_vec::<T>().map_err(|e| bad(format!("array {name} ({dtype:?}): {e}")))?;
    Ok((shape, data))
}

fn two_d(name: &str, shape: &[u64], bad: &dyn Fn(String) -> DemoError) -> Result<[usize; 2], DemoError> {
    match shape {
        [n, d] => Ok([*n as usize, *d as usize]),
        _ => Err(bad(format!("{name} has shape {shape:?}, expected (N, dim)"))),
    }
}

/// Writes a demonstrations file as `valex record-expert` does (for tests).
#[cfg(test)]
pub(crate) mod testing {
    use npyz::WriterBuilder;

    pub struct Arrays<'a> {
        pub obs: (&'a [f32], [u64; 2]),
        pub actions: (&'a [f32], [u64; 2]),
        pub next_obs: (&'a [f32], [u64; 2]),
        pub episode_starts: &'a [u8],
        pub returns: &'a [f32],
        pub metadata: &'a str,
    }

    fn put<T: npyz::Serialize + npyz::AutoSerialize + Copy>(
        npz: &mut npyz::npz::NpzWriter<std::io::BufWriter<std::fs::File>>,
        name: &str,
        data: &[T],
        shape: &[u64],
    ) {
        let mut w = npz.array::<T>(name, Default::default()).unwrap().default_dtype().shape(shape).begin_nd().unwrap();
        w.extend(data.iter().copied()).unwrap();
        w.finish().unwrap();
    }

    pub fn write(path: &std::path::Path, a: &Arrays<'_>) {
        let mut npz = npyz::npz::NpzWriter::create(path).unwrap();
        put(&mut npz, "obs", a.obs.0, &a.obs.1);
        put(&mut npz, "actions", a.actions.0, &a.actions.1);
        put(&mut npz, "next_obs", a.next_obs.0, &a.next_obs.1);
        put(&mut npz, "episode_starts", a.episode_starts, &[a.episode_starts.len() as u64]);
        put(&mut npz, "returns", a.returns, &[a.returns.len() as u64]);
        put(&mut npz, "metadata", a.metadata.as_bytes(), &[a.metadata.len() as u64]);
    }

    pub fn meta(env_id: &str) -> String {
        format!(r#"{{"format": "valex-demos-v1", "env_id": "{env_id}", "source": "test", "episodes": 2}}"#)
    }

    /// n transitions of an `obs_dim`/`act_dim` env in two episodes, values from `f`.
    pub fn simple(path: &std::path::Path, env_id: &str, n: usize, d: usize, act: usize, f: &dyn Fn(usize) -> f32) {
        let obs: Vec<f32> = (0..n * d).map(f).collect();
        let next: Vec<f32> = (0..n * d).map(|i| f(i + d)).collect();
        let actions: Vec<f32> = (0..n * act).map(|i| (f(i) * 0.37).sin()).collect();
        let mut starts = vec![0u8; n];
        starts[0] = 1;
        starts[n / 2] = 1;
        let (n, d, act) = (n as u64, d as u64, act as u64);
        write(
            path,
            &Arrays {
                obs: (&obs, [n, d]),
                actions: (&actions, [n, act]),
                next_obs: (&next, [n, d]),
                episode_starts: &starts,
                returns: &[1.0, -1.0],
                metadata: &meta(env_id),
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{meta, simple, write, Arrays};
    use super::*;

    /// A file in a folder of its own per test (tests run in parallel).
    fn tmp(test: &str, name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("valex-demos-{}-{test}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn reads_what_was_written_and_checks_env_and_dims() {
        let p = tmp("ok", "ok.npz");
        simple(&p, "Test-v0", 6, 3, 2, &|i| i as f32 * 0.5);
        let d = Demos::load(&p, Some("Test-v0")).unwrap();
        assert_eq!((d.len(), d.obs_dim, d.act_dim), (6, 3, 2));
        assert_eq!(d.obs[..4], [0.0, 0.5, 1.0, 1.5]);
        assert_eq!(d.next_obs[0], 1.5);
        assert_eq!(d.episode_starts, [1, 0, 0, 1, 0, 0]);
        assert_eq!(d.returns, [1.0, -1.0]);
        assert_eq!(d.meta.source, "test");
        d.check_dims(3, 2).unwrap();
        let e = d.check_dims(4, 2).unwrap_err().to_string();
        assert!(e.contains("environment's are 4 and 2"), "{e}");
        let e = Demos::load(&p, Some("Hopper-v5")).unwrap_err().to_string();
        assert!(e.contains("recorded on Test-v0") && e.contains("Hopper-v5"), "{e}");
        std::fs::remove_dir_all(p.parent().unwrap()).unwrap();
    }

    /// tests/golden/demos/small.npz is written by Python (`valex.demos`, tests/test_demos.py) with
    /// its numbers beside it in small.json: the reader must see exactly those numbers.
    #[test]
    fn reads_the_file_python_wrote_number_for_number() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/demos");
        let want: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("small.json")).unwrap()).unwrap();
        let d = Demos::load(&dir.join("small.npz"), Some(want["metadata"]["env_id"].as_str().unwrap())).unwrap();
        let flat = |key: &str| -> Vec<f32> {
            let v = &want[key];
            let rows: Vec<&serde_json::Value> = match v.as_array().unwrap().first() {
                Some(serde_json::Value::Array(_)) => {
                    v.as_array().unwrap().iter().flat_map(|r| r.as_array().unwrap()).collect()
                }
                _ => v.as_array().unwrap().iter().collect(),
            };
            rows.iter().map(|x| x.as_f64().unwrap() as f32).collect()
        };
        assert_eq!(d.obs, flat("obs"));
        assert_eq!(d.actions, flat("actions"));
        assert_eq!(d.next_obs, flat("next_obs"));
        assert_eq!(d.returns, flat("returns"));
        assert_eq!(d.episode_starts.iter().map(|&x| x as f32).collect::<Vec<_>>(), flat("episode_starts"));
        assert_eq!((d.len(), d.obs_dim, d.act_dim), (5, 3, 2));
        assert_eq!(d.meta.episodes, want["metadata"]["episodes"].as_u64());
        assert_eq!(d.meta.source, want["metadata"]["source"].as_str().unwrap());
    }

    #[test]
    fn bad_files_are_clear_errors() {
        let missing = Demos::load(&tmp("bad", "nope.npz"), None).unwrap_err().to_string();
        assert!(missing.contains("nope.npz") && missing.contains("cannot open"), "{missing}");
        let junk = tmp("bad", "junk.npz");
        std::fs::write(&junk, b"not a zip").unwrap();
        assert!(Demos::load(&junk, None).is_err());

        let (obs, next) = (vec![0f32; 12], vec![0f32; 12]);
        let actions = vec![0f32; 8];
        let starts = [1u8, 0, 0, 0];
        let good_meta = meta("Test-v0");
        let base = Arrays {
            obs: (&obs, [4, 3]),
            actions: (&actions, [4, 2]),
            next_obs: (&next, [4, 3]),
            episode_starts: &starts,
            returns: &[0.0],
            metadata: &good_meta,
        };
        let case = |name: &str, a: &Arrays<'_>| -> String {
            let p = tmp("bad", name);
            write(&p, a);
            Demos::load(&p, None).unwrap_err().to_string()
        };
        let short = vec![0f32; 6];
        let e = case("shape.npz", &Arrays { actions: (&short, [3, 2]), ..base });
        assert!(e.contains("shapes disagree"), "{e}");
        let mut nan = obs.clone();
        nan[5] = f32::NAN;
        let e = case("nan.npz", &Arrays { obs: (&nan, [4, 3]), ..base });
        assert!(e.contains("obs holds a non-finite value at flat index 5"), "{e}");
        let e = case("format.npz", &Arrays { metadata: r#"{"format": "other", "env_id": "x"}"#, ..base });
        assert!(e.contains("valex-demos-v1"), "{e}");
        let e = case("meta.npz", &Arrays { metadata: "{", ..base });
        assert!(e.contains("metadata is not valid JSON"), "{e}");
        let e = case("starts.npz", &Arrays { episode_starts: &[0, 0, 0, 0], ..base });
        assert!(e.contains("episode_starts[0]"), "{e}");
        std::fs::remove_dir_all(tmp("bad", "x").parent().unwrap()).unwrap();
    }
}
