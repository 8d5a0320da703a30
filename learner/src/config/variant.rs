//! Variants: TOML overlays (`configs/variants/<name>.toml`) merged over a preset before the
//! `--set` overrides, so that a method's variant is one file and one flag (`--variant NAME`)
//! rather than a row of `--set`s. An overlay holds only the keys it changes; its unknown keys are
//! refused by the same schema as the preset's. Its top-level `unset = ["selector.target_exploit_share",
//! "improving"]` first removes keys (or whole sections) that the preset or an earlier variant set,
//! back to the defaults in code: a TOML file cannot write "absent" for an optional key, and the
//! paper's M2 is the recommended preset without its additions.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// Where variant `name` lives: a path as given (it names a `.toml` or has a `/`), else
/// `variants/<name>.toml` beside the preset, else `configs/variants/<name>.toml` under the
/// working folder (a resumed run's preset is its own `config.toml`).
pub fn find(name: &str, preset: &Path) -> Result<PathBuf> {
    if name.ends_with(".toml") || name.contains('/') {
        let p = PathBuf::from(name);
        return if p.is_file() { Ok(p) } else { bail!("variant file {name} does not exist") };
    }
    let dirs: Vec<PathBuf> = [preset.parent().map(|d| d.join("variants")), Some(PathBuf::from("configs/variants"))]
        .into_iter()
        .flatten()
        .collect();
    if let Some(p) = dirs.iter().map(|d| d.join(format!("{name}.toml"))).find(|p| p.is_file()) {
        return Ok(p);
    }
    let known: Vec<String> = dirs
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .filter_map(|e| e.ok()?.file_name().to_str()?.strip_suffix(".toml").map(str::to_string))
        .collect();
    let looked: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    bail!(
        "no variant {name:?} in {}; there: {}",
        looked.join(" or "),
        if known.is_empty() { "none".to_string() } else { known.join(", ") }
    )
}

/// Merges variant file `path` over `doc`: tables key by key, any other value replaced; the
/// variant's name is appended to `run.variants`, which labels the run in reports.
pub fn apply(doc: &mut toml::Table, name: &str, path: &Path) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading variant {}", path.display()))?;
    let mut over: toml::Table = toml::from_str(&text).with_context(|| format!("in variant {}", path.display()))?;
    if let Some(keys) = over.remove("unset") {
        let toml::Value::Array(keys) = keys else { bail!("unset must be a list of keys, e.g. [\"improving\"]") };
        for key in keys {
            let toml::Value::String(key) = key else { bail!("unset must be a list of keys, not {key}") };
            unset(doc, &key)?;
        }
    }
    merge(doc, over);
    let label = Path::new(name).file_stem().and_then(|s| s.to_str()).unwrap_or(name).to_string();
    let run = doc.entry("run").or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(run) = run else { bail!("run is not a table") };
    match run.entry("variants").or_insert_with(|| toml::Value::Array(Vec::new())) {
        toml::Value::Array(list) => list.push(toml::Value::String(label)),
        _ => bail!("run.variants must be a list of variant names"),
    }
    Ok(())
}

/// Removes `key` (dotted) from `doc`; a key that is not set is an error, as a misspelt one would
/// otherwise change nothing.
fn unset(doc: &mut toml::Table, key: &str) -> Result<()> {
    let (parents, leaf) = match key.rsplit_once('.') {
        Some((p, l)) => (p.split('.').collect::<Vec<_>>(), l),
        None => (Vec::new(), key),
    };
    let mut table = doc;
    for p in parents {
        match table.get_mut(p) {
            Some(toml::Value::Table(t)) => table = t,
            _ => bail!("unset {key}: the config sets no [{p}] (only keys that are set can be unset)"),
        }
    }
    if table.remove(leaf).is_none() {
        bail!("unset {key}: the config does not set it (only keys that are set can be unset)");
    }
    Ok(())
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_merge_key_by_key_and_the_name_is_recorded() {
        let mut doc: toml::Table =
            toml::from_str("[run]\nname = \"t\"\n[ppo]\nhidden = [64, 64]\ngamma = 0.99\n").unwrap();
        let over: toml::Table = toml::from_str("[ppo]\ngamma = 0.9\n[sil]\nweight = 1.0\n").unwrap();
        merge(&mut doc, over);
        assert_eq!(doc["ppo"]["gamma"].as_float(), Some(0.9));
        assert_eq!(doc["ppo"]["hidden"].as_array().map(Vec::len), Some(2)); // kept
        assert_eq!(doc["sil"]["weight"].as_float(), Some(1.0));
    }

    #[test]
    fn an_unknown_variant_names_where_it_looked_and_what_is_there() {
        let dir = std::env::temp_dir().join(format!("valex-variant-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("variants")).unwrap();
        std::fs::write(dir.join("variants/fast.toml"), "[ppo]\nupdate_epochs = 2\n").unwrap();
        let preset = dir.join("p.toml");
        assert_eq!(find("fast", &preset).unwrap(), dir.join("variants/fast.toml"));
        let e = find("slow", &preset).unwrap_err().to_string();
        assert!(e.contains("\"slow\"") && e.contains("fast"), "{e}");
        assert!(find("nowhere/x.toml", &preset).is_err());
        let mut doc = toml::Table::new();
        apply(&mut doc, "fast", &dir.join("variants/fast.toml")).unwrap();
        apply(&mut doc, "fast", &dir.join("variants/fast.toml")).unwrap();
        assert_eq!(doc["run"]["variants"].as_array().map(Vec::len), Some(2));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unset_removes_keys_and_sections_before_the_merge_and_refuses_what_is_not_set() {
        let dir = std::env::temp_dir().join(format!("valex-unset-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let v = dir.join("plain.toml");
        std::fs::write(&v, "unset = [\"selector.target_exploit_share\", \"improving\"]\n[selector]\nsegment = 1\n")
            .unwrap();
        let mut doc: toml::Table = toml::from_str(
            "[selector]\nsegment = 32\ntarget_exploit_share = 0.5\n[improving]\npatience = 10\n[sil]\nweight = 1.0\n",
        )
        .unwrap();
        apply(&mut doc, "plain", &v).unwrap();
        let want: toml::Table =
            toml::from_str("[run]\nvariants = [\"plain\"]\n[selector]\nsegment = 1\n[sil]\nweight = 1.0\n").unwrap();
        assert_eq!(doc, want);
        // Again: neither key is set now, and a typo must not pass for a change.
        let e = apply(&mut doc, "plain", &v).unwrap_err().to_string();
        assert!(e.contains("unset selector.target_exploit_share: the config does not set it"), "{e}");
        std::fs::write(&v, "unset = \"improving\"\n").unwrap();
        assert!(apply(&mut doc, "plain", &v).unwrap_err().to_string().contains("must be a list"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
