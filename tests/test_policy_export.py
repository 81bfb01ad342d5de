"""The exported policy: torch actor → run dir → one .npz → numpy runtime (and ONNX), refusals."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from boomd.controllers import make_controller
from boomd.errors import BoomdError, ValidationError
from boomd.evaluate import evaluate
from boomd.plans import Plan, load_plan
from boomd.policy import FORMAT, load_policy, read_policy_file
from boomd.task import ObservationLayout

torch = pytest.importorskip("torch")

from learn.bptt import Actor  # noqa: E402
from learn.export import RUN_JSON, RUN_LAYERS, export_run, write_run_policy  # noqa: E402
from learn.networks import SquashedGaussianActor  # noqa: E402

LAYOUT = ObservationLayout("dh-preview", "precision")


def _run_meta(**extra):
    return {"algo": "test", "seed": 7, "iterations": 3, "wall_time_s": 0.1, "config": {"note": "unit test"}, **extra}


def _obs_batch(model, rng, n=64, layout=LAYOUT):
    from boomd.plans import sample_holes

    holes = sample_holes(rng, n)
    q = rng.uniform(model.q_min, model.q_max, (n, model.n_joints))
    return layout.build(model, q, np.array([h.collar_mm for h in holes]), np.array([h.toe_mm for h in holes]))


@pytest.fixture
def exported(tmp_path, model):
    torch.manual_seed(3)
    actor = Actor(LAYOUT.dim, model.n_joints, [256, 256], "elu")
    with torch.no_grad():  # make the output layer matter (its init is scaled down)
        actor.net[-1].weight.mul_(30.0)
    run = tmp_path / "run"
    write_run_policy(run, actor.export_layers(), "elu", LAYOUT, model, _run_meta())
    out = tmp_path / "policies" / "p.npz"
    result = export_run(run, out, model)
    return actor, run, out, result


def test_run_dir_holds_the_contract_files(exported, model):
    _, run, _, _ = exported
    meta = json.loads((run / RUN_JSON).read_text())
    for key in ("algo", "seed", "iterations", "activation", "observation", "boom_fingerprint", "source_revision",
                "wall_time_s", "cpu", "command", "config"):
        assert key in meta, key
    assert meta["observation"] == LAYOUT.to_dict() and meta["boom_fingerprint"] == model.fingerprint
    with np.load(run / RUN_LAYERS, allow_pickle=False) as data:
        assert sorted(data.files) == ["W0", "W1", "W2", "b0", "b1", "b2"]


def test_numpy_runtime_matches_the_torch_actor(exported, model, rng):
    actor, _, out, _ = exported
    policy = load_policy(out, model)
    obs = _obs_batch(model, rng)
    with torch.no_grad():
        expected = actor(torch.tensor(obs, dtype=torch.float32)).numpy()
    got = policy.act(obs)
    assert np.abs(expected).max() > 0.5  # a non-trivial actor (outputs far from 0)
    assert np.abs(got - expected).max() <= 1e-5
    # one observation at a time, as the daemon calls it
    assert np.abs(policy.act(obs[0]) - expected[0]).max() <= 1e-5
    np.testing.assert_allclose(policy.rates(obs[:4]), policy.act(obs[:4]) * model.a_max, rtol=1e-6)


def test_squashed_gaussian_actor_exports_its_mean(tmp_path, model, rng):
    """The RL actors hand over the deterministic action tanh(mean) through the same contract."""
    torch.manual_seed(0)
    actor = SquashedGaussianActor(LAYOUT.dim, model.n_joints)
    write_run_policy(tmp_path / "run", actor.export_layers(), "relu", LAYOUT, model, _run_meta(algo="dsac-t"))
    export_run(tmp_path / "run", tmp_path / "p.npz", model, onnx=False)
    obs = _obs_batch(model, rng, 16)
    with torch.no_grad():
        expected = actor.deterministic(torch.tensor(obs, dtype=torch.float32)).numpy()
    assert np.abs(load_policy(tmp_path / "p.npz", model).act(obs) - expected).max() <= 1e-5


def test_policy_file_is_one_pickle_free_npz_with_the_metadata(exported, model):
    _, _, out, result = exported
    layers, meta, sha = read_policy_file(out)
    assert sha == result["sha256"]
    assert meta["format"] == FORMAT
    for key in ("observation", "action_scale", "boom_fingerprint", "algo", "seed", "iterations", "source_revision",
                "eval", "layer_shapes", "activation"):
        assert key in meta, key
    assert meta["observation"]["representation"] == "dh-preview" and meta["observation"]["scaling"] == "precision"
    assert meta["action_scale"] == [float(x) for x in model.a_max]
    assert meta["layer_shapes"] == [[256, LAYOUT.dim], [256, 256], [model.n_joints, 256]]
    assert (meta["algo"], meta["seed"], meta["iterations"]) == ("test", 7, 3)
    with np.load(out, allow_pickle=False) as data:  # readable without pickle, float32 weights
        assert data["W0"].dtype == np.float32


def test_onnx_twin_matches_the_numpy_runtime(exported, model, rng):
    ort = pytest.importorskip("onnxruntime")
    _, _, out, result = exported
    assert result["onnx"] and result["onnx_max_abs_diff"] <= 1e-5
    policy = load_policy(out, model)
    obs = _obs_batch(model, rng).astype(np.float32)
    sess = ort.InferenceSession(result["onnx"], providers=["CPUExecutionProvider"])
    action, rates = sess.run(["action", "rates"], {"obs": obs})
    assert np.abs(action - policy.act(obs)).max() <= 1e-5
    assert np.abs(rates / model.a_max - policy.act(obs)).max() <= 1e-5


def test_refuses_a_policy_for_another_boom(exported, model):
    _, _, out, _ = exported
    other = dataclasses.replace(model, fingerprint="0123456789abcdef")
    with pytest.raises(ValidationError, match="boom fingerprint") as err:
        load_policy(out, other)
    assert model.fingerprint in str(err.value) and "0123456789abcdef" in str(err.value) and str(out) in str(err.value)


def test_refuses_a_policy_for_another_observation_layout(exported, model):
    _, _, out, _ = exported
    with pytest.raises(ValidationError, match="observation layout") as err:
        load_policy(out, model, ObservationLayout("cart-preview", "precision"))
    assert "dh-preview/precision" in str(err.value) and "cart-preview/precision" in str(err.value)
    with pytest.raises(ValidationError, match="observation layout"):
        load_policy(out, model, ObservationLayout("dh-preview", "paper"))
    assert load_policy(out, model, ObservationLayout("dh-preview", "precision")).layout == LAYOUT


def test_refuses_a_file_whose_weights_do_not_fit_its_layout(tmp_path, model):
    torch.manual_seed(0)
    paper = ObservationLayout("dh-preview", "paper")
    actor = Actor(paper.dim, model.n_joints, [16], "relu")
    write_run_policy(tmp_path / "run", actor.export_layers(), "relu", paper, model, _run_meta())
    export_run(tmp_path / "run", tmp_path / "p.npz", model, onnx=False)
    layers, meta, _ = read_policy_file(tmp_path / "p.npz")
    meta["observation"] = LAYOUT.to_dict()  # claims 26 inputs, W0 takes 14
    arrays = {f"{c}{i}": a for i, (w, b) in enumerate(layers) for c, a in (("W", w), ("b", b))}
    np.savez(tmp_path / "bad.npz", metadata=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(ValidationError, match="W0 takes 14 inputs"):
        load_policy(tmp_path / "bad.npz", model)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValidationError, match="not a boomd policy file"):
        load_policy(tmp_path / "junk.npz", model)


def test_write_run_policy_refuses_a_missing_key_or_wrong_shape(tmp_path, model):
    actor = Actor(LAYOUT.dim, model.n_joints, [8], "relu")
    with pytest.raises(ValidationError, match="config"):
        write_run_policy(tmp_path / "a", actor.export_layers(), "relu", LAYOUT, model,
                         {k: v for k, v in _run_meta().items() if k != "config"})
    with pytest.raises(ValidationError, match="inputs"):
        write_run_policy(tmp_path / "b", actor.export_layers(), "relu", ObservationLayout("cart-preview", "paper"), model, _run_meta())


def test_export_and_eval_cli_run_the_file(exported, tmp_path, model):
    _, run, _, _ = exported
    out = tmp_path / "cli" / "policy.npz"
    proc = subprocess.run([sys.executable, "-m", "boomd", "export", str(run), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert out.exists() and out.with_suffix(".onnx").exists()
    plan = Plan("two", load_plan().holes[:2])
    controller = make_controller(f"policy:{out}", model)
    result = evaluate(model, plan, controller, max_steps=5, progress=False)
    assert result["controller"]["sha256"] == load_policy(out, model).sha256
    proc = subprocess.run([sys.executable, "-m", "boomd", "export", str(tmp_path / "nowhere"), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "not a training run" in proc.stderr


def test_missing_policy_file_is_a_clear_error(model, tmp_path):
    with pytest.raises(BoomdError, match="not found"):
        make_controller(f"policy:{tmp_path / 'absent.npz'}", model)


def test_face_gap_observation_is_the_bits_gap_to_the_seeks_face_plane(tmp_path, model):
    """A layout with face_gap sees how far the bit is behind the seek's face plane (the collar's x,
    or the bit's x at the seek's start if that is further): numpy and torch alike, round-tripped
    through the policy file, and the controller takes the plane from where each seek began."""
    from boomd.kinematics import forward
    from boomd.plans import Hole
    from boomd.task import face_plane_x_mm

    layout = ObservationLayout("dh-preview", "precision", previous_command=True, face_gap=True)
    assert layout.dim == LAYOUT.dim + 8 + 2 and layout.names()[-2:] == ["face_gap_m", "clip100_face_gap"]
    assert ObservationLayout.from_dict(layout.to_dict()) == layout
    rng = np.random.default_rng(4)
    q = rng.uniform(model.q_min, model.q_max, (5, model.n_joints))
    tip_x = forward(model, q).tip_mm[:, 0]
    plane = tip_x + np.array([-2000.0, -3.0, 0.0, 4.0, 1500.0])  # past, just past, on, behind, far behind
    collar, toe = np.tile([6800.0, 0.0, 0.0], (5, 1)), np.tile([9800.0, 0.0, 0.0], (5, 1))
    obs = layout.build(model, q, collar, toe, face_x_mm=plane)
    np.testing.assert_allclose(obs[:, -2], (plane - tip_x) / 1000.0, atol=1e-9)
    np.testing.assert_allclose(obs[:, -1], [-1.0, -0.3, 0.0, 0.4, 1.0], atol=1e-9)
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    np.testing.assert_allclose(layout.build(model, t(q), t(collar), t(toe), xp=torch, face_x_mm=t(plane)).numpy(), obs,
                               atol=1e-9)
    with pytest.raises(ValueError, match="face_x_mm"):
        layout.build(model, q, collar, toe)
    assert face_plane_x_mm(6500.0, 6700.0) == 6700.0 and face_plane_x_mm(6800.0, 6700.0) == 6800.0

    torch.manual_seed(1)
    actor = Actor(layout.dim, model.n_joints, [32], "relu")
    write_run_policy(tmp_path / "run", actor.export_layers(), "relu", layout, model, _run_meta())
    export_run(tmp_path / "run", tmp_path / "face.npz", model, onnx=False)
    controller = make_controller(f"policy:{tmp_path / 'face.npz'}", model)
    assert controller.layout == layout
    hole = Hole("H1", np.array([6000.0, 300.0, 500.0]), np.array([9000.0, 300.0, 500.0]))
    start = np.array(model.home, float)
    controller.reset(start, hole)
    start_x = float(forward(model, start).tip_mm[0])
    assert controller.face_x_mm == max(6000.0, start_x)
    q_now = start + 0.01
    expected = actor(torch.as_tensor(layout.build(model, q_now, hole.collar_mm, hole.toe_mm, previous=np.zeros(8),
                                                  face_x_mm=controller.face_x_mm), dtype=torch.float32))
    np.testing.assert_allclose(controller.command(q_now, hole, previous=np.zeros(8)), expected.detach().numpy() * model.a_max,
                               rtol=1e-4, atol=1e-6)
    # a seek that begins past the collar's plane (the last hole was deeper): the plane is where it began
    deep = Hole("H2", np.array([start_x - 500.0, 0.0, 0.0]), np.array([start_x + 2500.0, 0.0, 0.0]))
    controller.command(start, deep)  # commanded without reset(): this seek starts here
    assert controller.face_x_mm == pytest.approx(start_x)
    # a start posture not known yet (no feedback): the collar's plane, so the observation stays finite
    controller.reset(np.full(model.n_joints, np.nan), hole)
    assert controller.face_x_mm == 6000.0
