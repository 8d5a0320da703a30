"""Demonstrations files (docs/design.md §5) and ``valex record-expert``: round trip, the golden file
a Rust reader checks against, every refusal of a bad file, and the CLI with both kinds of expert.

``python tests/test_demos.py`` rewrites tests/golden/demos/small.{npz,json} from
:func:`golden_demos` (only needed if the format changes)."""

import json
import struct
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from valex.cli import main
from valex.demos import FORMAT, Demos, load_demos, save_demos

GOLDEN = Path(__file__).resolve().parent / "golden" / "demos"
ROUNDABOUT = "valex/RoundaboutOneCar-v0"


def golden_demos() -> Demos:
    """Fixed, synthetic content: 2 kept episodes of 3 and 2 transitions, D = 3, A = 2, with values
    that are not exact in binary (0.1 steps) so a reader must get every bit right."""
    obs = (np.arange(15, dtype=np.float64).reshape(5, 3) * 0.1 - 0.7).astype(np.float32)
    next_obs = obs + np.float32(0.05)
    actions = np.array([[-1.0, 0.25], [0.5, -0.125], [1.0, 1.0], [0.3, -0.7], [0.0, 0.1]], np.float32)
    return Demos(
        obs,
        actions,
        next_obs,
        np.array([1, 0, 0, 1, 0], np.uint8),
        np.array([1.0, -0.5], np.float32),
        {
            "env_id": "valex/GoldenDemo-v0",
            "source": "synthetic (tests/test_demos.py)",
            "episodes": 3,
            "success_rate": 2 / 3,
            "kept": "success",
        },
    )


def _as_json(d: Demos) -> dict:
    return {
        "obs": d.obs.tolist(),
        "actions": d.actions.tolist(),
        "next_obs": d.next_obs.tolist(),
        "episode_starts": d.episode_starts.tolist(),
        "returns": d.returns.tolist(),
        "metadata": {"format": FORMAT, **d.metadata},
    }


def _assert_same(a: Demos, b: Demos):
    for k in ("obs", "actions", "next_obs", "episode_starts", "returns"):
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), k
    assert {**a.metadata, "format": FORMAT} == {**b.metadata, "format": FORMAT}


def test_round_trip_keeps_dtypes_and_values(tmp_path):
    d = golden_demos()
    path = save_demos(tmp_path / "sub" / "d.npz", d)  # parent created
    got = load_demos(path, "valex/GoldenDemo-v0")
    _assert_same(got, d)
    assert got.metadata["format"] == FORMAT and len(got) == 5 and not (tmp_path / "sub" / "d.npz.tmp").exists()
    with np.load(path) as z:  # what a Rust (npyz) reader sees: plain little-endian arrays, uint8 JSON
        assert {k: z[k].dtype.str for k in z.files} == {
            "obs": "<f4",
            "actions": "<f4",
            "next_obs": "<f4",
            "episode_starts": "|u1",
            "returns": "<f4",
            "metadata": "|u1",
        }
    with zipfile.ZipFile(path) as z:
        assert all(i.compress_type == zipfile.ZIP_STORED for i in z.infolist())


def test_golden_file_holds_the_numbers_of_its_json():
    got = load_demos(GOLDEN / "small.npz")
    want = json.loads((GOLDEN / "small.json").read_text())
    assert _as_json(got) == want
    _assert_same(got, golden_demos())
    assert (GOLDEN / "small.npz").stat().st_size < 20_000


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


def _arrays(**over):
    d = golden_demos()
    a = {
        "obs": d.obs,
        "actions": d.actions,
        "next_obs": d.next_obs,
        "episode_starts": d.episode_starts,
        "returns": d.returns,
        "metadata": np.frombuffer(json.dumps({"format": FORMAT, **d.metadata}).encode(), np.uint8),
    }
    a.update(over)
    return {k: v for k, v in a.items() if v is not None}


def _meta(**over):
    m = {"format": FORMAT, **golden_demos().metadata, **over}
    return np.frombuffer(json.dumps({k: v for k, v in m.items() if v is not None}).encode(), np.uint8)


@pytest.mark.parametrize(
    "over, message",
    [
        ({"next_obs": None}, "missing next_obs"),
        ({"obs": np.zeros((5, 4), np.float32)}, "shapes disagree"),
        ({"actions": np.zeros((4, 2), np.float32)}, "shapes disagree"),
        ({"obs": np.zeros(5, np.float32)}, "must be 2-D"),
        ({"obs": np.zeros((5, 3), np.float64)}, "obs has dtype float64"),
        ({"episode_starts": np.array([0, 0, 0, 1, 0], np.uint8)}, "start with 1"),
        ({"returns": np.zeros(3, np.float32)}, "returns"),
        ({"actions": np.array([[np.nan, 0]] * 5, np.float32)}, "actions holds 5 non-finite"),
        ({"next_obs": np.full((5, 3), np.inf, np.float32)}, "next_obs holds 15 non-finite"),
        ({"metadata": np.frombuffer(b"\xff\xfe", np.uint8)}, "not UTF-8 JSON"),
        ({"metadata": np.zeros(3, np.float32)}, "1-D uint8"),
        ({"metadata": _meta(format="other-v9")}, "this valex reads 'valex-demos-v1'"),
        ({"metadata": _meta(env_id=None)}, "lacks env_id"),
        ({"metadata": _meta(kept="some")}, "kept='some'"),
    ],
)
def test_bad_files_are_refused_with_the_reason(tmp_path, over, message):
    path = _write(tmp_path / "bad.npz", **_arrays(**over))
    with pytest.raises(ValueError, match=message):
        load_demos(path)


def test_wrong_env_missing_file_and_not_an_npz(tmp_path):
    path = save_demos(tmp_path / "d.npz", golden_demos())
    with pytest.raises(ValueError, match="for 'valex/GoldenDemo-v0', not 'Hopper-v5'"):
        load_demos(path, "Hopper-v5")
    with pytest.raises(FileNotFoundError):
        load_demos(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_demos(tmp_path / "junk.npz")


def _record(capsys, *args):
    rc = main(["record-expert", *args])
    out, err = capsys.readouterr()
    return rc, out, err


def test_record_expert_with_the_autopilot(tmp_path, capsys):
    out_file = tmp_path / "demos" / "one.npz"
    rc, out, err = _record(capsys, "--env", ROUNDABOUT, "--episodes", "3", "--out", str(out_file), "--seed", "11")
    assert rc == 0, err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["successes"] == 3 and s["success_rate"] == 1.0 and s["kept"] == "success" and s["kept_episodes"] == 3
    assert "3/3 episodes" in err  # progress on stderr
    d = load_demos(out_file, ROUNDABOUT)
    assert d.metadata == {
        "format": FORMAT,
        "env_id": ROUNDABOUT,
        "source": "autopilot",
        "episodes": 3,
        "success_rate": 1.0,
        "kept": "success",
    }
    assert len(d) == s["transitions"] and d.obs.shape[1] == 20 and d.actions.shape[1] == 2
    assert np.all(np.abs(d.actions) <= 1.0) and d.returns.tolist() == [1.0, 1.0, 1.0]
    starts = np.flatnonzero(d.episode_starts)
    ends = np.append(starts[1:], len(d)) - 1
    inner = np.setdiff1d(np.arange(len(d)), ends)
    np.testing.assert_array_equal(d.next_obs[inner], d.obs[inner + 1])  # next_obs is the next step's obs ...
    assert not any(np.array_equal(d.next_obs[e], d.obs[e + 1]) for e in ends[:-1])  # ... never the reset obs
    # episode i was reset with seed + i: the recording is reproducible
    import gymnasium as gym

    np.testing.assert_array_equal(d.obs[starts[1]], gym.make(ROUNDABOUT).reset(seed=12)[0])


def test_record_expert_keeps_failures_only_when_asked(tmp_path, capsys):
    rc, out, _ = _record(
        capsys,
        "--env",
        "valex/RoundaboutTwoCars-v0",
        "--episodes",
        "12",
        "--no-yield",
        "--keep",
        "all",
        "--out",
        str(tmp_path / "n.npz"),
        "--seed",
        "2000",
    )
    s = json.loads(out)
    assert rc == 0 and s["source"] == "autopilot-no-yield" and s["kept_episodes"] == 12 and s["successes"] < 12
    d = load_demos(tmp_path / "n.npz")
    assert d.metadata["kept"] == "all" and sorted(set(d.returns.tolist())) == [-1.0, 1.0]


def _export_policy(d: Path, env_id="Pendulum-v1", obs_dim=3, act_dim=1) -> Path:
    """A tiny valex-policy-v1 folder (one linear layer), as the learner exports."""
    rng = np.random.default_rng(0)
    tensors = {
        "policy.0.weight": rng.normal(0, 0.3, (act_dim, obs_dim)).astype("<f4"),
        "policy.0.bias": np.zeros(act_dim, "<f4"),
        "policy.log_std": np.zeros(act_dim, "<f4"),
    }
    header, blob = {}, b""
    for name, t in tensors.items():
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [len(blob), len(blob) + t.nbytes]}
        blob += t.tobytes()
    h = json.dumps(header).encode()
    d.mkdir(parents=True)
    (d / "exploit.safetensors").write_bytes(struct.pack("<Q", len(h)) + h + blob)
    (d / "policy.json").write_text(
        json.dumps(
            {
                "format": "valex-policy-v1",
                "method": "M1",
                "env_id": env_id,
                "obs_dim": obs_dim,
                "act_dim": act_dim,
                "act_low": [-2.0] * act_dim,
                "act_high": [2.0] * act_dim,
                "obs_mean": [0.0] * obs_dim,
                "obs_var": [1.0] * obs_dim,
                "obs_eps": 1e-8,
                "obs_clip": 10.0,
                "activations": ["identity"],
            }
        )
    )
    return d


def test_record_expert_with_an_exported_policy_keeps_all_episodes(tmp_path, capsys):
    pol = _export_policy(tmp_path / "run" / "policy")
    rc, out, err = _record(capsys, "--policy", str(pol), "--episodes", "2", "--out", str(tmp_path / "p.npz"))
    assert rc == 0, err
    s = json.loads(out)
    assert (s["env_id"], s["successes"], s["success_rate"], s["kept"], s["transitions"]) == (
        "Pendulum-v1",
        None,
        None,
        "all",
        400,
    )
    d = load_demos(tmp_path / "p.npz", "Pendulum-v1")
    assert d.metadata["source"] == f"policy:{pol}" and d.returns.shape == (2,) and np.all(d.returns < 0)
    assert np.all(np.abs(d.actions) <= 2.0)
    rc, _, err = _record(
        capsys,
        "--policy",
        str(pol),
        "--env",
        "Pendulum-v1",
        "--keep",
        "success",
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "q.npz"),
    )
    assert rc == 1 and "does not report info['is_success']" in err and not (tmp_path / "q.npz").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "Hopper-v5"], "autopilot drives only"),
        (["--env", ROUNDABOUT, "--episodes", "0"], "at least 1"),
        ([], "--env is required"),
    ],
)
def test_record_expert_errors(tmp_path, capsys, args, message):
    rc, _, err = _record(capsys, *args, "--out", str(tmp_path / "x.npz"))
    assert rc == 1 and message in err, err


def test_record_expert_refuses_a_policy_for_other_spaces(tmp_path, capsys):
    pol = _export_policy(tmp_path / "policy")
    rc, _, err = _record(capsys, "--policy", str(pol), "--env", ROUNDABOUT, "--out", str(tmp_path / "x.npz"))
    assert rc == 1 and "do not fit" in err
    rc, _, err = _record(capsys, "--policy", str(pol), "--no-yield", "--out", str(tmp_path / "x.npz"))
    assert rc == 1 and "--no-yield applies to the autopilot" in err


if __name__ == "__main__" and sys.argv[1:] == []:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    d = golden_demos()
    save_demos(GOLDEN / "small.npz", d)
    fields = _as_json(load_demos(GOLDEN / "small.npz"))
    (GOLDEN / "small.json").write_text(
        "{\n" + ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in fields.items()) + "\n}\n"
    )
    print(f"wrote {GOLDEN}/small.npz and small.json")
