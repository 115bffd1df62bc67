"""servo's Python package against the built-in laws and the CLI's outputs.

Run from the repository root: ``python -m pytest python/tests`` (after ``pip install ./python``).
"""

import filecmp
import json
import math
from pathlib import Path

import numpy as np
import pytest

import servo

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def scene(name="paper-fig4.toml"):
    return servo.Scene.load(str(CONFIGS / name))


def oracle_pbvs(s):
    """The 3D law from the true pose, written in numpy on the library's theta u."""
    lv, lw = s.gains

    def python_pbvs(obs):
        g = obs.goal_from_current
        v = -lv * (g[:3, :3].T @ g[:3, 3])
        w = -lw * servo.theta_u(g[:3, :3])
        return np.concatenate([v, w])

    python_pbvs.oracle = True
    return python_pbvs


def test_a_python_pbvs_on_the_true_pose_reproduces_the_oracle_run_byte_for_byte(tmp_path):
    s = scene()
    mine = servo.run(s, oracle_pbvs(s), out=str(tmp_path / "python"), image_every=0)
    theirs = servo.run(s, "pbvs-oracle", out=str(tmp_path / "oracle"), image_every=0)
    assert mine["status"] == theirs["status"] == "converged"
    assert mine["law"] == "python_pbvs"
    for table in ["steps.csv", "features.csv", "weights.csv"]:
        assert filecmp.cmp(tmp_path / "python" / table, tmp_path / "oracle" / table, shallow=False), table
    # The summaries differ only in the law's name.
    mine.pop("law"), theirs.pop("law")
    assert mine == theirs
    assert json.loads((tmp_path / "python" / "summary.json").read_text())["law"] == "python_pbvs"


def test_a_python_law_on_the_joint_estimate_converges_on_paper_fig4(tmp_path):
    s = scene()
    vision = servo.Vision(s)
    lv, lw = s.gains

    def fused_pbvs(obs):
        e = vision.update(obs)["estimate"]
        if "error" in e:
            raise RuntimeError(e["error"])
        r = e["R"]
        t = e["t_over_d"] * s.desired_depth / abs(e["det"])
        w = -lw * servo.theta_u(r)
        vision.applied(w)
        return np.concatenate([-lv * (r.T @ t), w])

    summary = servo.run(s, fused_pbvs, out=str(tmp_path / "run"), image_every=0)
    assert summary["status"] == "converged", summary["reason"]
    assert summary["steps"] < 1000
    for name in ["steps.csv", "features.csv", "weights.csv", "summary.json", "run.mcap", "scene.toml"]:
        assert (tmp_path / "run" / name).is_file(), name


def test_the_vision_pipeline_gives_every_planes_homography_and_the_estimate(tmp_path):
    s = scene("four-planes.toml")
    seen = {}

    def look(obs):
        if obs.step == 0:
            seen["out"] = servo.Vision(s).update(obs)
            seen["obs"] = obs
        return [0.0] * 6

    servo.run(s, look, out=str(tmp_path / "run"), image_every=0)
    out, obs = seen["out"], seen["obs"]
    assert [p["name"] for p in out["planes"]] == s.planes
    assert obs.measured.shape == (s.features, 2) and obs.goal.shape == (s.features, 2)
    assert obs.world_from_camera is None, "a law that is no oracle was given the truth"
    k_inv = np.linalg.inv(obs.K)
    for i, p in enumerate(out["planes"]):
        if p["H"] is None:
            continue
        h = p["H"]
        assert abs(np.linalg.svd(h, compute_uv=False)[1] - 1.0) < 1e-9, "not normalised"
        # H maps the plane's measured points onto their goal points (noise: a few pixels).
        on = (obs.plane_of == i) & obs.visible & obs.goal_visible
        cur = k_inv @ np.c_[obs.measured[on], np.ones(on.sum())].T
        goal = (obs.K @ (h @ cur))
        goal = (goal[:2] / goal[2]).T
        assert np.max(np.abs(goal - obs.goal[on])) < 5.0
    e = out["estimate"]
    assert "error" not in e
    assert abs(np.linalg.det(e["R"]) - 1.0) < 1e-9
    rules = {"pure-rotation", "visibility", "subspace", "second-plane", "epipolar", "temporal", "prior", "goal-normal"}
    assert e["rule"] in rules, e["rule"]
    assert len(e["candidates"]) in (1, 4)
    assert sum(p["lambda"] for p in out["planes"]) == pytest.approx(1.0)


def test_an_exception_in_a_python_law_ends_the_run_error_with_its_traceback(tmp_path):
    def broken(obs):
        raise ZeroDivisionError("the law divided by zero")

    summary = servo.run(scene(), broken, out=str(tmp_path / "run"), image_every=0)
    assert summary["status"] == "error"
    assert "Traceback" in summary["reason"] and "ZeroDivisionError: the law divided by zero" in summary["reason"]
    assert summary["steps"] == 1
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "error"


@pytest.mark.parametrize(
    "twist, why",
    [
        ([math.nan] * 6, "non-finite twist"),
        ([0.0] * 5, "5 numbers, not 6"),
        ("six", "not a sequence of 6 numbers"),
        (None, "not a sequence of 6 numbers"),
    ],
)
def test_a_twist_that_is_not_six_finite_numbers_ends_the_run_diverged(tmp_path, twist, why):
    summary = servo.run(scene(), lambda obs: twist, name="bad", out=str(tmp_path / "run"), image_every=0)
    assert summary["status"] == "diverged"
    assert why in summary["reason"]


def test_a_bad_scene_raises_scene_error_with_the_file_line_and_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((CONFIGS / "planar.toml").read_text().replace("fx = 800.0", "fx = -800.0", 1))
    with pytest.raises(servo.SceneError) as e:
        servo.Scene.load(str(bad))
    assert "bad.toml:8:6:" in str(e.value) and "camera.fx" in str(e.value), str(e.value)
    with pytest.raises(servo.SceneError):
        servo.Scene.load(str(tmp_path / "missing.toml"))


def test_a_run_folder_servo_did_not_write_is_not_replaced(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(OSError):
        servo.run(scene(), "pbvs-oracle", out=str(mine), force=True, image_every=0)
    assert (mine / "notes.txt").read_text() == "keep"


def test_a_python_law_may_not_take_a_built_in_laws_name_and_unknown_laws_are_refused():
    with pytest.raises(ValueError):
        servo.run(scene(), lambda obs: [0.0] * 6, name="proposed")
    with pytest.raises(ValueError):
        servo.run(scene(), "no-such-law")
    assert "proposed" in servo.laws()


def test_servo_compare_and_plot_read_a_folder_of_python_and_built_in_laws(tmp_path):
    import subprocess

    cli = ROOT / "target" / "release" / "servo"
    assert cli.is_file(), "build the command line first: cargo build --release"
    s = scene()
    servo.run(s, oracle_pbvs(s), out=str(tmp_path / "laws" / "python_pbvs"), image_every=0)
    servo.run(s, "proposed", out=str(tmp_path / "laws" / "proposed"), image_every=0)
    compare = subprocess.run([str(cli), "compare", str(tmp_path / "laws")], capture_output=True, text=True)
    assert compare.returncode == 0, compare.stderr
    assert "python_pbvs" in compare.stdout and "proposed" in compare.stdout
    plot = subprocess.run([str(cli), "plot", str(tmp_path / "laws")], capture_output=True, text=True)
    assert plot.returncode == 0, plot.stderr
    assert any((tmp_path / "laws" / "figures").glob("*.png"))


def test_the_readmes_example_law_runs_and_converges(tmp_path, monkeypatch, capsys):
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Your own law in Python", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    out = tmp_path / "my_pbvs"
    code = code.replace('"runs/paper-fig4/my_pbvs"', repr(str(out)))
    monkeypatch.chdir(ROOT)
    exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.split()[:1] == ["converged"]
    assert (out / "run.mcap").is_file()


def test_a_simulation_stepped_from_python_is_the_same_run(tmp_path):
    s = scene()
    lv, lw = s.gains
    sim = servo.Simulation(s, name="stepped", out=str(tmp_path / "stepped"), oracle=True, image_every=0)
    assert sim.running and sim.status is None
    steps = 0
    while (obs := sim.observe()) is not None:
        assert obs.step == steps
        g = obs.goal_from_current
        sim.apply(np.concatenate([-lv * (g[:3, :3].T @ g[:3, 3]), -lw * servo.theta_u(g[:3, :3])]))
        steps += 1
    assert not sim.running and sim.status == "converged"
    assert sim.summary["steps"] == steps + 1  # the last row is the converged pose
    servo.run(s, "pbvs-oracle", out=str(tmp_path / "oracle"), image_every=0)
    for table in ["steps.csv", "features.csv", "weights.csv"]:
        assert filecmp.cmp(tmp_path / "stepped" / table, tmp_path / "oracle" / table, shallow=False), table


def test_a_simulation_is_used_in_order_and_closing_it_early_ends_the_run_error(tmp_path):
    s = scene()
    sim = servo.Simulation(s, name="early", out=str(tmp_path / "early"), image_every=0)
    with pytest.raises(RuntimeError):
        sim.apply([0.0] * 6)  # nothing observed yet
    obs = sim.observe()
    assert obs.world_from_camera is None, "no truth for a law that is no oracle"
    with pytest.raises(RuntimeError):
        sim.observe()  # the last observation has no twist
    sim.apply([0.0] * 6)
    sim.observe()
    sim.close()
    assert sim.status == "error" and "closed before its run ended" in sim.summary["reason"]
    assert sim.summary["steps"] == 2 and sim.observe() is None
    assert json.loads((tmp_path / "early" / "summary.json").read_text())["status"] == "error"
    bad = servo.Simulation(s, name="bad", out=str(tmp_path / "bad"), image_every=0)
    bad.observe()
    bad.apply([1.0, 2.0])
    assert bad.observe() is None and bad.status == "diverged"


def test_ctrl_c_ends_a_run_interrupted_with_its_folder_and_raises(tmp_path):
    import os
    import signal
    import threading

    def impatient(obs):
        if obs.step == 3:
            raise KeyboardInterrupt
        return [0.0] * 6

    with pytest.raises(KeyboardInterrupt):
        servo.run(scene(), impatient, out=str(tmp_path / "python"), image_every=0)
    summary = json.loads((tmp_path / "python" / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["steps"] == 5
    # A built-in law runs without the interpreter lock: Ctrl-C still reaches it.
    endless = scene().changed("[stop]\ntranslation = 0.0\n[control]\nmax_steps = 100000000")
    threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
    with pytest.raises(KeyboardInterrupt):
        servo.run(endless, "pbvs-oracle", out=str(tmp_path / "built-in"), image_every=0, log_every=100000)
    summary = json.loads((tmp_path / "built-in" / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["steps"] < 100000000


def test_a_changed_scene_is_validated_again():
    s = scene().changed("[noise]\npixel_sigma = 0.0")
    assert s.name == "paper-fig4"
    with pytest.raises(servo.SceneError) as e:
        scene().changed("[control]\ndt = -1.0")
    assert "control.dt" in str(e.value)


def test_a_batch_mixing_built_in_and_python_laws_gives_the_clis_rows_for_the_built_in_one(tmp_path):
    import csv
    import subprocess

    s = scene()

    class Stepper:
        """A law with state (its own step count): a fresh one each run."""

        oracle = True

        def __init__(self):
            self.calls = 0
            self.pbvs = oracle_pbvs(s)

        def __call__(self, obs):
            assert self.calls == obs.step, "a law instance was shared between runs"
            self.calls += 1
            return self.pbvs(obs)

    table = servo.batch(s, 6, 7, ["proposed", oracle_pbvs(s), Stepper], out=str(tmp_path / "py"), jobs=2)
    assert sorted(row["law"] for row in table) == ["Stepper", "proposed", "python_pbvs"]
    cli = ROOT / "target" / "release" / "servo"
    assert cli.is_file(), "build the command line first: cargo build --release"
    done = subprocess.run(
        [str(cli), "batch", str(CONFIGS / "paper-fig4.toml"), "--runs", "6", "--seed", "7",
         "--law", "proposed,pbvs-oracle", "--out", str(tmp_path / "cli"), "--quiet"],
        capture_output=True, text=True,
    )
    assert done.returncode == 0, done.stderr

    def rows(folder, law):
        with open(tmp_path / folder / "runs.csv") as f:
            return [r for r in csv.DictReader(f) if r["law"] == law]

    assert rows("py", "proposed") == rows("cli", "proposed") and len(rows("cli", "proposed")) == 6
    # Both Python laws are the oracle: their rows are pbvs-oracle's but for the name.
    for name in ["python_pbvs", "Stepper"]:
        mine = [{**r, "law": "pbvs-oracle"} for r in rows("py", name)]
        assert mine == rows("cli", "pbvs-oracle"), name
    # The CLI reads the folder: figures, and a baseline naming a Python law.
    plot = subprocess.run([str(cli), "plot", str(tmp_path / "py")], capture_output=True, text=True)
    assert plot.returncode == 0, plot.stderr
    baseline = tmp_path / "baseline.toml"
    baseline.write_text('[Stepper]\nconvergence_rate = ">= 1.0"\n')
    check = subprocess.run([str(cli), "check", str(tmp_path / "py"), "--baseline", str(baseline)],
                           capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr


def test_a_batch_refuses_laws_named_twice_and_a_law_class_that_cannot_be_made_fails_its_runs(tmp_path):
    s = scene()
    with pytest.raises(ValueError):
        servo.batch(s, 2, 1, [oracle_pbvs(s), oracle_pbvs(s)], out=str(tmp_path / "twice"))

    class Broken:
        def __init__(self):
            raise RuntimeError("no law today")

    table = servo.batch(s, 2, 1, [Broken], out=str(tmp_path / "broken"))
    assert table[0]["law"] == "Broken" and table[0]["convergence_rate"] == 0.0
    import csv

    with open(tmp_path / "broken" / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(r["status"] == "error" and "no law today" in r["reason"] for r in rows)


def test_a_simulation_of_a_built_in_law_stepped_with_its_own_twists_is_that_laws_run(tmp_path):
    s = scene()
    sim = servo.Simulation(s, law="proposed", out=str(tmp_path / "stepped"), image_every=0)
    seen = 0
    while (obs := sim.observe()) is not None:
        assert obs.world_from_camera is None
        sim.apply()  # the law's own twist
        seen += 1
    assert sim.status == "converged" and sim.summary["law"] == "proposed"
    servo.run(s, "proposed", out=str(tmp_path / "run"), image_every=0)
    for table in ["steps.csv", "features.csv", "weights.csv"]:
        assert filecmp.cmp(tmp_path / "stepped" / table, tmp_path / "run" / table, shallow=False), table
    # Without a law of its own, None is no twist.
    bare = servo.Simulation(s, name="bare", out=str(tmp_path / "bare"), image_every=0)
    bare.observe()
    bare.apply(None)
    assert bare.observe() is None and bare.status == "diverged"
    with pytest.raises(ValueError):
        servo.Simulation(s, law="no-such-law")


def test_the_vision_pipeline_runs_either_estimator(tmp_path):
    s = scene("four-planes.toml")
    out = {}

    def look(obs):
        if obs.step == 0:
            for estimator in ["joint", "fused", "single-plane"]:
                out[estimator] = servo.Vision(s, estimator=estimator).update(obs)["estimate"]
        return [0.0] * 6

    servo.run(s, look, out=str(tmp_path / "run"), image_every=0)
    assert "error" not in out["joint"] and "error" not in out["fused"]
    assert abs(np.linalg.det(out["joint"]["R"]) - 1.0) < 1e-9
    # The paper's decomposition of H_res under noise: H_res is not exactly R + t m^T, so its R
    # is a rotation only to the noise level.
    assert abs(np.linalg.det(out["fused"]["R"]) - 1.0) < 1e-3
    # Both near the same motion, by different means.
    assert np.linalg.norm(out["joint"]["R"] - out["fused"]["R"]) < 0.05
    # One plane's homography: a rotation to the noise level, and the plane named.
    assert out["single-plane"]["plane"] in s.planes
    assert out["joint"]["plane"] is None and out["fused"]["plane"] is None
    assert abs(np.linalg.det(out["single-plane"]["R"]) - 1.0) < 1e-3
    with pytest.raises(ValueError, match="single-plane"):
        servo.Vision(s, estimator="best")
    # The filtered estimator needs the loop's twists: not a pipeline of one frame.
    with pytest.raises(ValueError, match="servo.Simulation"):
        servo.Vision(s, estimator="filtered")


def test_the_gymnasium_environment_runs_an_episode_to_the_goal(tmp_path):
    from servo.gym import ServoEnv

    s = scene()
    env = ServoEnv(s, out=str(tmp_path / "episode"), oracle=True)
    pbvs = oracle_pbvs(s)
    obs, info = env.reset(seed=3)
    assert obs["measured"].shape == (s.features, 2) and env.action_space.shape == (6,)
    rewards, done, steps = [], False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(pbvs(info["observation"]))
        rewards.append(reward)
        done = terminated or truncated
        steps += 1
    assert info["status"] == "converged" and terminated and not truncated
    assert rewards[0] < rewards[-2] <= 0.0 and rewards[-1] == 0.0
    assert info["summary"]["steps"] == steps + 1
    assert json.loads((tmp_path / "episode" / "summary.json").read_text())["seed"] == 3
    # A second episode replaces the first's folder.
    env.reset(seed=4)
    env.close()
    assert json.loads((tmp_path / "episode" / "summary.json").read_text())["seed"] == 4


def test_a_python_laws_name_follows_the_scene_name_rule():
    for bad in ["", "-x", "a b", "x" * 65, "=sum"]:
        with pytest.raises(ValueError):
            servo.Simulation(scene(), name=bad)


def test_a_law_sees_the_believed_camera(tmp_path):
    s = scene().changed("[calibration]\nfx_error = 0.25\ncx_error = 40.0")
    truth = scene().k
    assert abs(s.k[0, 0] - 1.25 * truth[0, 0]) < 1e-9 and abs(s.k[0, 2] - truth[0, 2] - 40.0) < 1e-9
    seen = []

    def look(obs):
        seen.append(np.array(obs.K))
        return [0.0] * 6

    servo.run(s, look, out=str(tmp_path / "run"), image_every=0)
    assert np.array_equal(seen[0], s.k)


def test_a_law_sees_the_twist_the_arm_executed_and_when_it_is_called_again(tmp_path):
    # Two periods of latency and a new image every third period: the law is called at steps
    # 0, 3, 6, ...; what the arm executed over the period before a call is the command of
    # three periods earlier (the command of the image before, held and delayed).
    s = scene().changed("[robot]\nlatency_steps = 2\ncamera_every = 3\n[control]\nmax_steps = 40")
    seen = []

    def law(obs):
        seen.append((obs.step, np.array(obs.executed), obs.image_period, obs.dt))
        return [0.01 * (len(seen)), 0.0, 0.0, 0.0, 0.0, 0.02]

    servo.run(s, law, out=str(tmp_path / "run"), image_every=0)
    steps = [k for k, _, _, _ in seen]
    assert steps[:5] == [0, 3, 6, 9, 12]
    assert all(abs(p - 3 * dt) < 1e-12 for _, _, p, dt in seen)
    assert np.array_equal(seen[0][1], np.zeros(6))
    for i in range(1, len(seen)):
        # Over step 3 i - 1 the arm executed the command of step 3 i - 3, the one call i - 1
        # returned (0.01 i).
        want = [0.01 * i, 0.0, 0.0, 0.0, 0.0, 0.02]
        assert np.allclose(seen[i][1], want), (i, seen[i][1])
