"""Issue 35: numbers that pass the decoder but would poison training, end to end with M1 on
Hopper-v5 through bench/ops/poison.py's env wrapper. One observation of 1e25 (or NaN) per actor costs
a chunk and the run goes on, finite; an env that keeps returning 1e25 stops the run within 60 s
with an error naming the actor, the field and the value (before: a silent resync loop)."""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench" / "ops"))
sys.path.insert(0, str(ROOT / "bench"))
import poison  # noqa: E402


def test_one_bad_observation_is_refused_and_a_broken_env_stops_the_run(tmp_path):
    out = tmp_path / "poison.json"
    argv = ["--methods", "m1", "--streams", "observation", "--total-steps", "6144", "--work", str(tmp_path)]
    poison.main([*argv, "--out", str(out)])
    cases = json.loads(out.read_text())["figures"]["cases"]
    once = [c for c in cases if c["injected"] == "once per actor process"]
    assert [c["value"] for c in once] == [1e25, "nan"]
    for c in once:
        assert c["outcome"] == "survived with final metrics finite", c
        assert c["refused"]["guard/refused/actor-0/obs"] == 1 and c["refused"]["guard/refused/actor-1/obs"] == 1, c
    (broken,) = [c for c in cases if c["injected"] != "once per actor process"]
    assert broken["outcome"] == "stopped" and broken["seconds_to_outcome"] <= 60, broken
    assert "chunks in a row refused" in broken["error"] and "obs[0] = 1e25" in broken["error"], broken["error"]
