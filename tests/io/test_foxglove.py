"""Foxglove outputs (jaxest.foxglove): the frames compose, the world frame carries the walk
across the stance switches, and the messages are what Foxglove's published schemas describe,
read by the TypeScript reader Foxglove uses (where Node.js is installed)."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from jaxest import foxglove, io, rotations
from jaxest.logs import foxglove as foxglove_impl

ROOT = Path(__file__).resolve().parents[2]
CURVE = ROOT / "data" / "curve.mcap"


@pytest.fixture(scope="module")
def curve():
    return io.read_log(CURVE)


def test_the_world_frame_accumulates_the_stance_switches(curve):
    tr = curve.truth
    P = foxglove.poses(curve, tr.x_V, tr.x_S, tr.com_position)
    sw = np.flatnonzero(curve.switch)
    assert sw.size >= 4 and np.abs(curve.switch_yaw[sw]).max() > 0.05  # a curve: I turns
    # in I the COM jumps where I turns at a switch; in world it moves on smoothly
    jump_I = np.linalg.norm(np.diff(tr.com_position, axis=0), axis=1)
    jump_w = np.linalg.norm(np.diff(P.com[0], axis=0), axis=1)
    assert jump_I[sw - 1].max() > 0.01
    assert jump_w.max() < 0.003  # < 1.5 m/s x 2 ms
    # the stance foot's frame T moves by the switch's shift, turned into world
    T_w = P.world_I[0] + rotations.rotate(P.world_I[1], P.I_T[0])
    k = sw[1]
    shift_w = rotations.rotate(P.world_I[1][k - 1], np.r_[curve.switch_shift[k], 0.0])
    np.testing.assert_allclose(T_w[k] - T_w[k - 1], shift_w, atol=2e-3)
    yaw = foxglove.world_yaw(curve.switch, curve.switch_yaw)
    assert yaw[-1] == pytest.approx(curve.switch_yaw[sw].sum())
    for _p, q in P:
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    # T's z axis has the planes' inclinations (side exactly, front to second order)
    n = rotations.rotate(P.I_T[1], np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(np.arctan2(n[:, 0], n[:, 2]), tr.x_S[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.arctan2(n[:, 1], n[:, 2]), tr.x_V[:, 0], atol=1e-6)


def test_the_messages_follow_the_frames(curve):
    tr = curve.truth
    tops = foxglove.topics(curve, tr.x_V, tr.x_S, tr.com_position, rate_hz=50)
    tf, com = tops["/foxglove/tf"], tops["/foxglove/com"]
    assert tf.schema == "foxglove.FrameTransforms" and com.schema == "foxglove.PoseInFrame"
    assert len(tf.t_ns) == pytest.approx((curve.t_ns[-1] - curve.t_ns[0]) / 2e7, abs=1)
    msgs = list(tf.messages)
    links = [(t["parent_frame_id"], t["child_frame_id"]) for t in msgs[0]["transforms"]]
    assert links == [("world", "I"), ("I", "T"), ("T", "imu"), ("T", "right_foot"),
                     ("T", "left_foot")]
    k = int(np.searchsorted(curve.t_ns, tf.t_ns[7]))
    right = msgs[7]["transforms"][3]
    assert right["timestamp"] == {"sec": int(curve.t_ns[k] // 10**9),
                                  "nsec": int(curve.t_ns[k] % 10**9)}
    assert [right["translation"][a] for a in "xyz"] == curve.right_foot_position[k].tolist()
    pose = list(com.messages)[7]
    assert pose["frame_id"] == "world"
    assert foxglove.topics(curve, tr.x_V, tr.x_S, tr.com_position, rate_hz=0) == {}


def _estimate_of_truth(log):
    """The outputs ``jaxest filter`` writes, with the truth as the estimate (no filter run)."""
    from jaxest import pipeline

    tr = log.truth
    T = log.t_ns.shape[0]
    return pipeline.LogEstimate(
        mean=np.concatenate([tr.x_V, tr.x_S, tr.external_force[:, [1, 0]],
                             np.zeros((T, 2))], axis=1), P_diag=np.full((T, 16), 1e-6),
        com_position=tr.com_position, com_velocity=tr.com_velocity,
        log_likelihood=np.zeros(T), nis=np.zeros(T), dof=np.zeros(T), iterations=np.ones(T),
        converged=np.ones(T, bool), reset=np.zeros(T, bool), smoothed_mean=None,
        smoothed_P_diag=None)


def test_the_layout_plots_topics_and_fields_the_files_have(curve, tmp_path):
    from jaxest import pipeline

    out = tmp_path / "est.mcap"
    pipeline.write_outputs(out, curve, _estimate_of_truth(curve))
    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    have = {**pipeline.read_topics(CURVE, ["/truth", "/imu"]),
            **pipeline.read_topics(out, ["/estimate", "/external_force", "/terrain"])}
    paths = [p["value"] for c in panels.values() for p in c.get("paths", [])]
    assert len(paths) >= 10
    for path in paths:
        topic, rest = path.split(".", 1)
        field, index = rest.rstrip("]").split("[")
        assert topic in have and field in have[topic], path
        assert int(index) < have[topic][field].shape[1], path

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    assert panels["3D!jaxest"]["followTf"] in foxglove.FRAMES


def _node_tools(tmp_root: Path) -> Path:
    """A folder with @mcap/core, @foxglove/schemas, ajv and fzstd installed (npm), cached in
    .pytest_cache; skips where Node.js or the npm registry is not available."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        pytest.skip("Node.js is not installed: the @mcap/core check is manual (README)")
    folder = ROOT / ".pytest_cache" / "node-mcap-core"
    if not (folder / "node_modules" / "@foxglove" / "schemas").is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        r = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--prefix", str(folder),
                            "@mcap/core@2", "@foxglove/schemas@2", "ajv@8", "fzstd@0.1"],
                           capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            pytest.skip(f"npm install failed (no registry?): {r.stderr[-500:]}")
    shutil.copy(Path(__file__).with_name("read_with_mcap_core.js"), folder / "read.js")
    return folder


def _read_with_node(folder: Path, path: Path) -> dict:
    r = subprocess.run(["node", str(folder / "read.js"), str(path)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_the_output_opens_with_mcap_core_and_matches_foxgloves_schemas(curve, tmp_path):
    from jaxest import pipeline

    folder = _node_tools(tmp_path)
    tr = curve.truth
    T = curve.t_ns.shape[0]
    out = tmp_path / "est.mcap"
    pipeline.write_outputs(out, curve, _estimate_of_truth(curve))
    got = _read_with_node(folder, out)
    assert got["errors"] == []
    t = got["topics"]
    assert t["/estimate"] == {"schema": "jaxest.Estimate", "encoding": "json", "count": T,
                              "validated": 0}
    n = len(foxglove_impl._every(curve.t_ns, foxglove.RATE_HZ))
    assert t["/foxglove/tf"]["validated"] == n and t["/foxglove/com"]["validated"] == n
    # the check can fail: a transform without its z is refused by the published schema
    bad = tmp_path / "bad.mcap"
    msg = {"transforms": [{"timestamp": {"sec": 1, "nsec": 0}, "parent_frame_id": "world",
                           "child_frame_id": "I", "translation": {"x": 0.0, "y": 0.0},
                           "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}]}
    io.write_estimate(bad, curve.t_ns[:1], tr.x_V[:1], tr.x_S[:1], np.ones((1, 6)),
                      np.ones((1, 6)), tr.com_position[:1], tr.com_velocity[:1],
                      message_topics={"/foxglove/tf": (
                          "foxglove.FrameTransforms", foxglove.FRAME_TRANSFORMS_SCHEMA,
                          curve.t_ns[:1], [msg])})
    assert "must have required property 'z'" in " ".join(_read_with_node(folder, bad)["errors"])


def test_poses_at_some_rows_are_those_rows_of_every_pose(curve):
    """The writer computes the frames at the kept (50 Hz) steps only: the same numbers."""
    tr = curve.truth
    rows = np.arange(3, curve.t.shape[0], 37)
    every, some = foxglove.poses(curve, tr.x_V, tr.x_S, tr.com_position), foxglove.poses(
        curve, tr.x_V, tr.x_S, tr.com_position, rows=rows)
    for (p, q), (ps, qs) in zip(every, some):
        np.testing.assert_array_equal(p[rows], ps)
        np.testing.assert_array_equal(q[rows], qs)


def test_an_output_written_a_block_at_a_time_is_the_whole_estimates_file(curve, tmp_path):
    """``open_outputs`` (what ``jaxest filter`` writes as its filter goes), given the steps in
    blocks of 1 to 1000 steps (some without a step of the Foxglove topics), writes the file
    ``write_outputs`` writes of the whole estimate, byte for byte: the topics, the 50 Hz
    frames, the chunks, the health metadata. A block that does not come after the steps
    before it is refused, and no file is left."""
    from jaxest import pipeline
    from jaxest.core import health as H

    T = curve.t_ns.shape[0]
    ratio = np.random.default_rng(0).uniform(0.5, 2.0, T)
    est = _estimate_of_truth(curve)._replace(health=np.zeros(T, np.int32), nis_ratio=ratio)
    est = est._replace(health_summary=H.summarize(H.StepHealth(est.health, ratio)))
    whole, blocks = tmp_path / "whole.mcap", tmp_path / "blocks.mcap"
    pipeline.write_outputs(whole, curve, est, metadata={"steps": str(T)})
    cuts = [0, 1, 2, 3, 30, 1030, 1031, T]
    with pipeline.open_outputs(blocks, curve) as out:
        for s, e in zip(cuts, cuts[1:]):
            out.add(s, pipeline.LogEstimate._make(
                a[s:e] if isinstance(a, np.ndarray) else a for a in est))
        out.finish(est.health_summary, 0, {"steps": str(T)})
    assert blocks.read_bytes() == whole.read_bytes()
    late = tmp_path / "late.mcap"
    with pytest.raises(ValueError, match="is not after the messages written before"):
        with pipeline.open_outputs(late, curve) as out:
            out.add(10, pipeline.LogEstimate._make(
                a[10:20] if isinstance(a, np.ndarray) else a for a in est))
            out.add(5, pipeline.LogEstimate._make(
                a[5:20] if isinstance(a, np.ndarray) else a for a in est))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocks.mcap", "whole.mcap"]
