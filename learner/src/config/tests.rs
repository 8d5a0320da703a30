use super::*;

#[test]
fn set_overrides_pass_the_same_checks() {
    let dir = std::env::temp_dir().join(format!("valex-set-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("c.toml");
    std::fs::write(&path, MINIMAL).unwrap();
    let sets = [
        "reward.normalize=false",
        "icm.eta = 0.25",
        "selector.policy_data=own",
        "selector.off_policy=vtrace",
        "selector.stuck_signal=extrinsic",
        "run.method=m2",
    ]
    .map(String::from);
    let c = Config::load_with(&path, &[], &sets, &[]).unwrap();
    assert!(!c.reward.normalize);
    assert_eq!(c.icm.eta, 0.25);
    assert_eq!(c.selector.policy_data, PolicyData::Own);
    assert_eq!(c.selector.off_policy, OffPolicy::Vtrace);
    assert_eq!(c.selector.stuck_signal, StuckSignal::Extrinsic);
    assert_eq!(c.run.method, Method::M2);
    let e = Config::load_with(&path, &[], &["ppo.learning_rat=1".into()], &[]).unwrap_err();
    assert!(format!("{e:#}").contains("learning_rat"), "{e:#}");
    assert!(Config::load_with(&path, &[], &["novalue".into()], &[]).is_err());
    assert!(Config::load_with(&path, &[], &["run.name.x=1".into()], &[]).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

#[test]
fn the_recommended_variant_is_the_documented_row_of_sets() {
    let preset = configs().join("mountaincar-m2.toml");
    let sets = [
        "sil.weight=1.0",
        "selector.segment=32",
        "selector.target_exploit_share=0.5",
        "improving.patience=10",
        "improving.extrinsic_weight=1.0",
        "improving.episodic=false",
        "improving.sil_weight=0.0",
        "improving.target_exploit_share=0.9",
        "improving.segment=1",
        "improving.explore_update_epochs=4",
    ]
    .map(String::from);
    let by_sets = Config::load_with(&preset, &[], &sets, &[]).unwrap();
    let by_variant = Config::load_with(&preset, &["recommended".into()], &[], &[]).unwrap();
    assert_eq!(by_variant.run.variants, ["recommended"]);
    let mut unlabelled = by_variant.clone();
    unlabelled.run.variants.clear();
    assert_eq!(toml::to_string(&unlabelled).unwrap(), toml::to_string(&by_sets).unwrap());
    // --set still has the last word.
    let c = Config::load_with(&preset, &["recommended".into()], &["sil.weight=0.5".into()], &[]).unwrap();
    assert_eq!(c.sil.weight, 0.5);
}

#[test]
fn every_variant_loads_and_validates_over_every_preset_of_its_methods() {
    for v in std::fs::read_dir(configs().join("variants")).unwrap() {
        let name = v.unwrap().path().file_stem().unwrap().to_str().unwrap().to_string();
        // The bonus baselines run on the M1 path; valex's variants on M2 and M3.
        let methods: &[&str] = if name.ends_with("_bonus") { &["m1"] } else { &["m2", "m3"] };
        // `paper` removes what `recommended` adds: it applies over it.
        let stack: Vec<String> =
            if name == "paper" { vec!["recommended".into(), name.clone()] } else { vec![name.clone()] };
        for p in std::fs::read_dir(configs()).unwrap().map(|e| e.unwrap().path()) {
            let stem = p.file_stem().unwrap().to_str().unwrap().to_string();
            if p.extension().is_some_and(|e| e == "toml") && methods.iter().any(|m| stem.ends_with(m)) {
                let c = Config::load_with(&p, &stack, &[], &[])
                    .unwrap_or_else(|e| panic!("{name} over {}: {e:#}", p.display()));
                c.validate().unwrap_or_else(|e| panic!("{name} over {}: {e:#}", p.display()));
            }
        }
    }
}

#[test]
fn the_paper_variant_over_the_recommended_one_is_the_plain_preset_to_the_bit() {
    for p in std::fs::read_dir(configs()).unwrap().map(|e| e.unwrap().path()) {
        let stem = p.file_stem().unwrap().to_str().unwrap().to_string();
        if p.extension().is_none_or(|e| e != "toml") || !(stem.ends_with("m2") || stem.ends_with("m3")) {
            continue;
        }
        let plain = Config::load_with(&p, &[], &[], &[]).unwrap();
        let stacked = ["recommended".to_string(), "paper".to_string()];
        let mut paper = Config::load_with(&p, &stacked, &[], &[]).unwrap();
        assert_eq!(paper.run.variants, stacked);
        paper.run.variants.clear();
        assert_eq!(toml::to_string(&paper).unwrap(), toml::to_string(&plain).unwrap(), "{}", p.display());
    }
}

/// What a preset resolves to, as the run's config.toml would hold it; `None` if it does not.
fn resolved(doc: &toml::Table) -> Option<String> {
    let c: Config = toml::Value::Table(doc.clone()).try_into().ok()?;
    Some(toml::to_string(&c).unwrap())
}

#[test]
fn no_preset_sets_a_key_to_the_value_it_has_in_code() {
    // A preset says what differs from the defaults, so a reader sees what the task needs.
    let mut same = Vec::new();
    for p in std::fs::read_dir(configs()).unwrap().map(|e| e.unwrap().path()) {
        if p.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let doc: toml::Table = toml::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        let full = resolved(&doc).unwrap_or_else(|| panic!("{} does not load", p.display()));
        for (section, table) in &doc {
            let Some(t) = table.as_table() else { continue };
            for key in t.keys() {
                let mut less = doc.clone();
                less[section].as_table_mut().unwrap().remove(key);
                if resolved(&less).as_ref() == Some(&full) {
                    same.push(format!("{}: {section}.{key}", p.file_name().unwrap().to_string_lossy()));
                }
            }
        }
    }
    assert!(same.is_empty(), "keys set to their defaults: {same:?}");
}

const MINIMAL: &str = "[run]\nname = \"t\"\ntotal_steps = 4096\n[env]\nid = \"Hopper-v5\"\n";

#[test]
fn minimal_config_gets_cleanrl_defaults() {
    let c = Config::parse(MINIMAL).unwrap();
    c.validate().unwrap();
    assert_eq!(c.rollout.batch_steps, 2048);
    assert_eq!(c.ppo.update_epochs, 10);
    assert_eq!(c.rollout.steps_per_chunk().unwrap(), 2048);
    assert_eq!(c.num_iterations(), 2);
    assert_eq!(c.run_dir(), PathBuf::from("runs/t"));
    assert_eq!(c.env.backend, EnvBackend::Gymnasium);
}

#[test]
fn m2_variant_knobs_are_checked() {
    let with = |extra: &str| Config::parse(&format!("{MINIMAL}{extra}")).unwrap().validate();
    with("[selector]\ntarget_exploit_share = 0.5\n[explore]\nextrinsic_weight = 0.3\nepisodic = false\n").unwrap();
    let m2 = |extra: &str| {
        Config::parse(&format!("{}{extra}", MINIMAL.replace("[run]\n", "[run]\nmethod = \"m2\"\n"))).unwrap().validate()
    };
    m2("[sil]\nweight = 1.0\n[improving]\npatience = 10\nextrinsic_weight = 1.0\nepisodic = false\nsil_weight = 0.0\nsegment = 1\n")
        .unwrap();
    m2("[explore]\nupdate_epochs = 4\n[improving]\npatience = 10\nexplore_update_epochs = 2\n").unwrap();
    m2("[selector]\ntarget_exploit_share = 0.5\n[improving]\npatience = 10\ntarget_exploit_share = 0.9\n").unwrap();
    for (extra, key) in [
        ("[improving]\nexplore_update_epochs = 2\n", "need improving.patience"),
        ("[improving]\npatience = 10\nexplore_update_epochs = 0\n", "explore.update_epochs must be at least 1"),
        ("[improving]\nsil_weight = 0.0\n", "need improving.patience"),
        ("[improving]\npatience = 0\n", "improving.patience must lie"),
        ("[improving]\npatience = 10\ntolerance = 1.0\n", "improving.tolerance must lie"),
        ("[improving]\npatience = 10\ntolerance = nan\n", "improving.tolerance must lie"),
        ("[improving]\npatience = 10\nextrinsic_weight = -1.0\n", "extrinsic_weight must be"),
        ("[improving]\npatience = 10\nsil_weight = nan\n", "sil.weight"),
        ("[improving]\npatience = 10\ntarget_exploit_share = 0.9\n", "needs selector.target_exploit_share"),
        (
            "[selector]\ntarget_exploit_share = 0.5\n[improving]\npatience = 10\ntarget_exploit_share = 1.0\n",
            "improving.target_exploit_share",
        ),
        ("[selector]\ntarget_exploit_share = 0.9\nstuck_share = 0.5\n[improving]\npatience = 10\n", "choose one"),
    ] {
        let e = m2(extra).unwrap_err();
        assert!(format!("{e:#}").contains(key), "{extra}: {e:#}");
    }
    let e = with("[improving]\npatience = 10\n").unwrap_err();
    assert!(format!("{e:#}").contains("needs method M2 or M3"), "{e:#}");
    for (extra, key) in [
        ("[selector]\ntarget_exploit_share = 1.0\n", "target_exploit_share"),
        ("[selector]\ntarget_exploit_share = 0.0\n", "target_exploit_share"),
        ("[selector]\nstuck_share = 0.5\n", "needs selector.target_exploit_share"),
        ("[selector]\ntarget_exploit_share = 0.9\nstuck_share = 1.5\n", "stuck_share must lie"),
        ("[selector]\ntarget_exploit_share = 0.5\nstuck_share = 0.9\n", "below selector.target_exploit_share"),
        ("[selector]\ntarget_exploit_share = 0.9\nstuck_share = 0.5\npatience = 0\n", "selector.patience must lie"),
        (
            "[selector]\ntarget_exploit_share = 0.9\nstuck_share = 0.5\npatience = 9223372036854775807\n",
            "selector.patience must lie",
        ),
        ("[explore]\nextrinsic_weight = -1.0\n", "extrinsic_weight"),
        ("[explore]\nextrinsic_weight = nan\n", "extrinsic_weight"),
        ("[explore]\nupdate_epochs = 0\n", "explore.update_epochs must be at least 1"),
    ] {
        let e = with(extra).unwrap_err();
        assert!(format!("{e:#}").contains(key), "{extra}: {e:#}");
    }
    let d = Config::parse(MINIMAL).unwrap();
    assert_eq!((d.selector.target_exploit_share, d.explore.extrinsic_weight, d.explore.episodic), (None, 0.0, true));
}

#[test]
fn env_backend_is_checked_by_name_and_by_id() {
    let c = Config::parse(&MINIMAL.replace("[env]\n", "[env]\nbackend = \"envpool\"\n")).unwrap();
    c.validate().unwrap();
    assert_eq!((c.env.backend, c.env.backend.name()), (EnvBackend::Envpool, "envpool"));
    let e = Config::parse(&MINIMAL.replace("[env]\n", "[env]\nbackend = \"brax\"\n")).unwrap_err();
    let e = format!("{e:#}");
    assert!(e.contains("brax") && e.contains("gymnasium") && e.contains("envpool"), "{e}");
    let c = Config::parse(
        &MINIMAL.replace("Hopper-v5", "Pendulum-v1").replace("[env]\n", "[env]\nbackend = \"envpool\"\n"),
    )
    .unwrap();
    let e = format!("{:#}", c.validate().unwrap_err());
    assert!(e.contains("Pendulum-v1") && e.contains("Hopper-v5, HalfCheetah-v5, Walker2d-v5"), "{e}");
    let mut c = Config::parse(&MINIMAL.replace("Hopper-v5", "Pendulum-v1")).unwrap();
    c.validate().unwrap();
    c.env.backend = EnvBackend::Envpool;
    assert!(c.validate().is_err());
}

#[test]
fn typos_and_bad_values_are_refused_with_the_key() {
    let e = Config::parse(&format!("{MINIMAL}[ppo]\nlearning_rat = 1.0\n")).unwrap_err();
    assert!(format!("{e:#}").contains("learning_rat"), "{e:#}");
    let mut c = Config::parse(MINIMAL).unwrap();
    c.rollout.actors = 3;
    assert!(format!("{:#}", c.validate().unwrap_err()).contains("does not split evenly"));
    let mut c = Config::parse(MINIMAL).unwrap();
    c.run.name = "a/b".into();
    assert!(c.validate().is_err());
    let mut c = Config::parse(MINIMAL).unwrap();
    c.env.obs_layout = Some("observation:4x".into());
    assert!(format!("{:#}", c.validate().unwrap_err()).contains("env.obs_layout"));
}

#[test]
fn shipped_presets_parse_and_validate() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let c = Config::load(&path).unwrap();
            c.validate().unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 5, "expected the shipped presets in {}", dir.display());
}
