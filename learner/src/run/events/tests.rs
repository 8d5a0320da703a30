use super::*;

const MAZE: &str = "achieved_goal:2,desired_goal:2,observation:4";

fn config(layout: Option<&str>) -> Config {
    let mut cfg =
        Config::parse("[run]\nname = \"t\"\ntotal_steps = 4096\n[env]\nid = \"PointMaze_Medium-v3\"\n").unwrap();
    cfg.env.obs_layout = layout.map(str::to_string);
    cfg.validate().unwrap();
    cfg
}

fn hello(layout: &str) -> Hello {
    Hello {
        actor_id: "a".into(),
        env_id: "PointMaze_Medium-v3".into(),
        num_envs: 1,
        obs_dim: 8,
        obs_layout: layout.into(),
        act_dim: 2,
        act_low: vec![-1.0; 2],
        act_high: vec![1.0; 2],
        seed: 0,
        host: "h".into(),
        pid: 1,
        software: "t".into(),
    }
}

fn spaces(layout: &str) -> Spaces {
    let h = hello(layout);
    crate::wire::spaces(&h)
}

#[test]
fn a_hello_of_another_layout_is_refused_naming_both() {
    let shuffled = "desired_goal:2,achieved_goal:2,observation:4";
    // Against the config's env.obs_layout, before any actor was accepted.
    let e = check_hello(&config(Some(MAZE)), None, &hello(shuffled)).unwrap_err();
    assert!(e.contains(shuffled) && e.contains(MAZE), "{e}");
    // Against the first accepted actor's when the config leaves it unset; a Box's "" too.
    let e = check_hello(&config(None), Some(&spaces(MAZE)), &hello("")).unwrap_err();
    assert!(e.contains("\"\"") && e.contains(MAZE), "{e}");
    assert!(check_hello(&config(None), None, &hello(shuffled)).is_ok());
    assert!(check_hello(&config(None), Some(&spaces(MAZE)), &hello(MAZE)).is_ok());
    assert!(check_hello(&config(Some(MAZE)), Some(&spaces(MAZE)), &hello(MAZE)).is_ok());
}
fn episode(actor: &str, version: u64, eval_request: Option<u64>) -> EpisodeStats {
    EpisodeStats {
        actor_id: actor.into(),
        policy_version: version,
        env_index: 0,
        episode_return: 1.0,
        length: 10,
        success: None,
        exploit_share: 1.0,
        eval_request,
    }
}

#[test]
fn evaluation_episodes_count_only_from_the_asked_actor_at_the_asked_version() {
    let mut evals = BTreeMap::new();
    evals.insert(7, PendingEval { version: 4, global_step: 0, target: "a".into(), episodes: Vec::new() });
    assert_eq!(episode_fate(&episode("a", 4, Some(7)), &evals, 5), EpisodeFate::Eval(7));
    assert_eq!(episode_fate(&episode("a", 5, Some(7)), &evals, 5), EpisodeFate::Eval(7)); // or newer
                                                                                          // Before: any sender's episodes joined any id.
    assert_eq!(episode_fate(&episode("b", 4, Some(7)), &evals, 5), EpisodeFate::Refused);
    assert_eq!(episode_fate(&episode("a", 3, Some(7)), &evals, 5), EpisodeFate::Refused);
    assert_eq!(episode_fate(&episode("a", 4, Some(8)), &evals, 5), EpisodeFate::Refused);
    // A version never published: before, stored for ever in pending_episodes.
    assert_eq!(episode_fate(&episode("a", 6, None), &evals, 5), EpisodeFate::Refused);
    assert_eq!(episode_fate(&episode("a", 6, Some(7)), &evals, 5), EpisodeFate::Refused);
    assert_eq!(episode_fate(&episode("b", 5, None), &evals, 5), EpisodeFate::Training);
}
