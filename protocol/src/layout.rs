//! Hello's `obs_layout`: where each leaf of a Dict / Tuple observation space lies in the flat
//! observation vector that Gymnasium's `spaces.flatten` makes of it (valex's actors flatten such
//! spaces with `FlattenObservation`).
//!
//! The string is empty for a Box space. Otherwise it lists the leaves in flatten order as
//! `path:shape` entries joined by `,`: `path` is the leaf's Dict keys and Tuple indices joined
//! by `.`, each byte outside `A-Z a-z 0-9 _ -` of a key written `%XX` (upper-case hex);
//! `shape` is the leaf's flattened shape, its dimensions joined by `x` (a Box's own shape, empty
//! for a 0-d Box; `n` for a Discrete's one-hot). Leaf i's slice starts where leaf i-1's ends,
//! e.g. `achieved_goal:2,desired_goal:2,observation:4` is `obs[0:2]`, `obs[2:4]`, `obs[4:8]`.
//! `actor-py/valex/envs.py` (`obs_layout`, `obs_slices`) writes and reads the same format.

/// One leaf of a layout: its (escaped) path and flattened shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Leaf {
    pub path: String,
    pub shape: Vec<u64>,
}

impl Leaf {
    /// Values the leaf fills in the flat observation (1 for a 0-d leaf).
    pub fn size(&self) -> u64 {
        self.shape.iter().fold(1u64, |n, &d| n.saturating_mul(d))
    }
}

fn path_ok(path: &str) -> bool {
    path.split('.').all(|name| {
        !name.is_empty() && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'%')
    })
}

/// The leaves of a layout string, or why it is not one.
pub fn parse(layout: &str) -> Result<Vec<Leaf>, String> {
    if layout.is_empty() {
        return Ok(Vec::new());
    }
    layout
        .split(',')
        .map(|entry| {
            let (path, shape) = entry.rsplit_once(':').ok_or_else(|| format!("{entry:?} is not path:shape"))?;
            if !path_ok(path) {
                return Err(format!("{path:?}: a path is names of A-Z a-z 0-9 _ - %XX joined by '.'"));
            }
            let shape = if shape.is_empty() {
                Vec::new()
            } else {
                shape
                    .split('x')
                    // Digits only: `u64::from_str` would also take a leading '+', which Python's parse refuses.
                    .map(|d| {
                        d.parse::<u64>()
                            .ok()
                            .filter(|_| d.bytes().all(|b| b.is_ascii_digit()))
                            .ok_or_else(|| format!("{entry:?}: shape {shape:?} is not dims joined by 'x'"))
                    })
                    .collect::<Result<Vec<u64>, String>>()?
            };
            Ok(Leaf { path: path.to_string(), shape })
        })
        .collect()
}

/// The flat observation size a layout describes (`None` for the empty layout of a Box).
pub fn size(layout: &str) -> Result<Option<u64>, String> {
    let leaves = parse(layout)?;
    Ok((!leaves.is_empty()).then(|| leaves.iter().fold(0u64, |n, l| n.saturating_add(l.size()))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_dict_tuple_and_scalar_leaves() {
        let leaves = parse("achieved_goal:2,obs.0:3x4,height:,a%2Cb:5").unwrap();
        let shapes: Vec<_> = leaves.iter().map(|l| (l.path.as_str(), l.shape.clone(), l.size())).collect();
        assert_eq!(
            shapes,
            [("achieved_goal", vec![2], 2), ("obs.0", vec![3, 4], 12), ("height", vec![], 1), ("a%2Cb", vec![5], 5)]
        );
        assert_eq!(size("achieved_goal:2,desired_goal:2,observation:4").unwrap(), Some(8));
        assert_eq!(size("").unwrap(), None);
    }

    #[test]
    fn refuses_malformed_layouts() {
        for bad in ["x", "a:2,", ":2", "a b:2", "a..b:2", "a:2x", "a:-1", "a:+1", "a:2,b"] {
            assert!(parse(bad).is_err(), "{bad:?} parsed");
        }
    }
}
