# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Thesis chapter 4 with ground truth
#
# Chapter 4 of the thesis compares four variants of the estimator (force-sensor model **KMS**
# versus modelled contact **KON**, measurements **z_acc** versus **z_full**) and tests the chosen
# one against parameter errors, pushes and a board on the floor. It had no ground truth, so every
# verdict there is by eye on plots. Here the logs come from the 3-D simulator, which records the
# true state, so each verdict becomes a number:
#
# 1. z_acc versus z_full: observability, trace(P), drift (sec. 4.1/4.2, `studies.findings`);
# 2. KMS versus KON (sec. 4.1/4.2);
# 3. robustness to parameter errors (sec. 4.3);
# 4. pushes (sec. 4.3);
# 5. the board (sec. 4.3, fig. 4.15);
# 6. the external-force extension the thesis proposes in ch. 5.
#
# Every variant uses implicit Euler with Newton (the thesis's explicit Euler diverges on the stiff
# contact law, see the README) and the thesis's SIM presets, on the sample logs of `data/` (6 s;
# the board log 10 s), simulated by `data/make_samples.py`. Run time: about two minutes on two
# cores, nearly all of it XLA compilation, once per estimator configuration.

# %%
# %matplotlib inline
import os, tempfile, time
from pathlib import Path

import numpy as np
import matplotlib.pyplot as plt
from IPython.display import Markdown, display

from jaxest.evaluation import markdown_table

ROOT = next(p for p in (Path.cwd(), *Path.cwd().parents) if (p / "data" / "walk.mcap").is_file())
DATA = ROOT / "data"
OUT = Path(os.environ.get("JAXEST_NOTEBOOK_OUT") or tempfile.mkdtemp(prefix="jaxest-nb-"))
OUT.mkdir(parents=True, exist_ok=True)


def table(header, rows, fmt="{:.3g}"):
    """Show rows as a Markdown table (numbers formatted with fmt)."""
    display(Markdown(markdown_table(header, rows, fmt)))


T_START = time.perf_counter()
print("repository:", ROOT, "| outputs go to:", OUT)

# %%
import sys

import jax
import jaxest  # noqa: F401  (float64)
from jaxest import io, pipeline, plots
from jaxest.biped import estimator as E
from jaxest.core import data as core_data
from jaxest.core import ekf
from jaxest.core.types import Gaussian

sys.path.insert(0, str(ROOT))  # studies/: the research scripts beside the packages
from studies import findings

LOGS = {name: io.read_log(DATA / f"{name}.mcap", require_truth=True)
        for name in ("walk", "step_in_place", "push_x_75")}
T_LOG = LOGS["walk"].t.shape[0]              # 3000 steps = 6 s; the first second is standing
FULL = E.EstimatorConfig.thesis()            # KON, z_full: the thesis's final choice
ACC = E.EstimatorConfig.thesis(meas="ACC")
KMS = E.EstimatorConfig.thesis(model="KMS")
FORCE = E.EstimatorConfig.thesis(external_force=True)
print({k: f"{v.t.shape[0]} steps" for k, v in LOGS.items()})

# %% [markdown]
# A small helper filters one log with the core filter, `jax.jit(jaxest.core.filter)`. This is
# the call `studies.findings` makes, so for logs of the same length all of them share one
# compiled program per configuration. A shorter log is padded with masked steps (pure
# predictions, `core.data.stack_steps`) to that length, for the same reason, and a longer one
# (the 10 s board log) is filtered in pieces of that length, each starting from the belief the
# one before ended with: the filter is a scan, so this is exact. The RMSE helper
# grades the estimate against `/truth`, per plane: inclination, rate, height, horizontal velocity
# and horizontal position.

# %%
_filter = jax.jit(ekf.filter)
STATE = {"phi": 0, "z": 1, "pos": 2, "dphi": 3, "dz": 4, "v": 5}


def run(log, config, params=None):
    """Filter one log; returns (mean (T, n), P diagonal (T, n), steps)."""
    steps = pipeline.steps_from_log(log, config)
    T = steps.z.shape[0]
    n = -(-T // T_LOG)  # pieces of T_LOG steps, the last one padded
    padded = jax.tree_util.tree_map(lambda a: a[0], core_data.stack_steps([steps], n * T_LOG)[0])
    params = pipeline.params_from_log(log, "SIM", config) if params is None else params
    model, noise = E.make_model(config), pipeline.noise_for("SIM", config)
    belief, mean, P = E.initial_belief(params, padded), [], []
    for i in range(n):
        piece = jax.tree_util.tree_map(lambda a: a[i * T_LOG:(i + 1) * T_LOG], padded)
        res = _filter(model, params, noise, belief, piece)
        belief = Gaussian(res.filtered.mean[-1], res.filtered.cov[-1])
        mean.append(np.asarray(res.filtered.mean))
        P.append(np.asarray(np.diagonal(res.filtered.cov, axis1=1, axis2=2)))
    return np.concatenate(mean)[:T], np.concatenate(P)[:T], steps


def truth12(log):
    return np.concatenate([log.truth.x_V, log.truth.x_S], axis=1)


def rmse(mean, log, keys=("phi", "dphi", "z", "v"), window=slice(None)):
    """{'phi_V': ..., 'phi_S': ...}: RMSE over the window, per plane."""
    e = (mean[:, :12] - truth12(log))[window]
    return {f"{k}_{p}": float(np.sqrt(np.mean(e[:, STATE[k] + 6 * i] ** 2)))
            for k in keys for i, p in enumerate("VS")}


def seconds(log):
    return log.t - log.t[0]


# %% [markdown]
# ## 1. z_acc versus z_full (thesis 4.1/4.2)
#
# The thesis found that with the raw IMU accelerations as measurements (z_acc) trace(P) grows
# without bound, and that the linearised system at t = 5 s is not fully observable; with the
# integrated accelerations (z_full, Z = I) trace(P) stays bounded. The horizontal position drifts
# in both, because it acts on nothing in the dynamics. `studies.findings.measure` computes these
# quantities; here on the stepping-in-place log, the thesis's long-term test case.

# %%
f = {meas: findings.measure(LOGS["step_in_place"], meas) for meas in ("FULL", "ACC")}
pair = lambda p: f"{p[0]:.1e} → {p[1]:.1e}"
table(["meas", "rank at 5 s (of 12)", "trace(P) 1 s", "3 s", "end", "d trace/dt [1/s]",
       "horiz. position error, first → last s [m]", "horiz. velocity error [m/s]", "z error [m]"],
      [[m, x.rank_5s, x.trace_1s, x.trace_3s, x.trace_end, x.trace_slope, pair(x.position_error),
        pair(x.velocity_error), pair(x.z_error)] for m, x in f.items()])

# %%
walk = LOGS["walk"]
t = seconds(walk)
runs = {"FULL": run(walk, FULL), "ACC": run(walk, ACC)}
sip_full = run(LOGS["step_in_place"], FULL)
fig, ax = plt.subplots(1, 3, figsize=(15, 3.6))
for meas, (mean, P, _) in runs.items():
    ax[0].semilogy(t, P[:, :12].sum(axis=1), label=f"trace(P), {meas}")
    ax[0].semilogy(t, ((mean[:, :12] - truth12(walk)) ** 2).sum(axis=1), lw=0.5,
                   label=f"squared error (truth), {meas}")
ax[0].set_title("walk: trace(P) against the true squared error")
ax[0].set_xlabel("t [s]")
ax[0].legend(fontsize=7)
for meas, (mean, P, _) in runs.items():
    ax[1].plot(t, mean[:, 11] - walk.truth.x_S[:, 5], lw=0.8, label=f"dx_S error, {meas}")
ax[1].set_title("walk: horizontal velocity error (side plane)")
ax[1].set_ylabel("[m/s]")
ax[1].set_xlabel("t [s]")
ax[1].legend(fontsize=7)
mean, _, _ = sip_full
sip = LOGS["step_in_place"]
ax[2].plot(seconds(sip), 1e3 * (mean[:, 8] - sip.truth.x_S[:, 2]), "C0", label="x_S error [mm]")
ax[2].plot(seconds(sip), 1e3 * (mean[:, 11] - sip.truth.x_S[:, 5]), "C2",
           label="dx_S error [mm/s]")
ax[2].set_title("step in place, z_full: position drifts, velocity does not")
ax[2].set_xlabel("t [s]")
ax[2].legend(fontsize=7)
fig.tight_layout()
plt.show()
e = {m: rmse(runs[m][0], walk) for m in runs}
table(["walk, RMSE over 6 s", *e["FULL"]], [[m, *e[m].values()] for m in e])

# %% [markdown]
# The thesis's verdicts hold, now with numbers: under z_acc the linearisation has rank 10 of 12
# (the two horizontal positions are unobservable) and trace(P) grows linearly, by the preset
# process noise of the unobserved positions; under z_full trace(P) settles. The truth adds what
# the thesis could not see: trace(P) under z_acc says nothing about the actual error, which stays
# small, because the growth sits entirely in the two positions that nothing observes; and z_full's
# horizontal position error grows over the log while its velocity error does not.
#
# ## 2. KMS versus KON (thesis 4.1/4.2)
#
# KMS drives the single body with the measured ankle wrenches; KON models the ground contact. The
# thesis reports strong drift of KMS's translational states, good rotational states with both,
# and a KMS rate that follows the gyro almost unchanged (no smoothing, no lag), against about
# 40 ms of lag for KON on the real robot.

# %%
runs["KMS"] = run(walk, KMS)
dt = float(np.median(walk.dt))
gyro = np.asarray(runs["FULL"][2].u.imu.dphi)
rows = []
for name in ("FULL", "KMS"):
    mean = runs[name][0]
    e = rmse(mean, walk, keys=("phi", "dphi", "z", "v", "pos"))
    lag = plots.phase_lag(mean[:, 9], gyro[:, 1], dt)
    gap = np.sqrt(np.mean((mean[:, 9] - gyro[:, 1]) ** 2))
    rows.append(["KON" if name == "FULL" else "KMS", e["phi_V"], e["phi_S"], e["dphi_V"],
                 e["dphi_S"], e["z_S"], e["v_S"], e["pos_S"], 1e3 * lag, gap])
table(["model (z_full)", "phi_V", "phi_S", "dphi_V", "dphi_S", "z_S", "dx_S", "x_S",
       "rate lag behind gyro [ms]", "RMS(rate - gyro) [rad/s]"], rows)

fig, ax = plt.subplots(1, 3, figsize=(15, 3.4))
ax[0].plot(t, walk.truth.x_S[:, 1] * 1e3, "k", lw=1, label="truth")
ax[1].plot(t, walk.truth.x_S[:, 5], "k", lw=1, label="truth")
ax[2].plot(t, gyro[:, 1], color="0.7", lw=0.5, label="gyro")
ax[2].plot(t, walk.truth.x_S[:, 3], "k", lw=1, label="truth")
for name, c in (("FULL", "C0"), ("KMS", "C3")):
    mean = runs[name][0]
    lab = "KON" if name == "FULL" else "KMS"
    ax[0].plot(t, mean[:, 7] * 1e3, c, lw=0.8, label=lab)
    ax[1].plot(t, mean[:, 11], c, lw=0.8, label=lab)
    ax[2].plot(t, mean[:, 9], c, lw=0.8, label=lab)
ax[0].set_ylabel("z_S [mm]")
ax[1].set_ylabel("dx_S [m/s]")
ax[2].set_ylabel("dphi_S [rad/s]")
ax[2].set_xlim(3.0, 4.0)
for a in ax:
    a.set_xlabel("t [s]")
    a.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# The RMSE columns are against the truth; the last two compare the rate estimate with the gyro
# it smooths. With the truth the comparison the thesis could only make on plots, and for the
# rotational states only on the real robot, becomes a table: how far KMS's translational states
# drift, how its rotational states compare with KON's, and what KON's smoothing of the rate costs
# in lag.
#
# ## 3. Robustness to parameter errors (thesis 4.3)
#
# The thesis ran the estimator with 0.9/1.1 times the robot mass, 0.75/2 times the inertias and
# 0.8/1.2 times the contact stiffness and damping. The estimator's parameters are a PyTree
# (`EstimatorParams`), so a wrong model is a `_replace` away, on the same compiled program. The
# truth stays the nominal robot.

# %%
nominal = pipeline.params_from_log(walk, "SIM", FULL)
robot, contact = nominal.biped.robot, nominal.biped.contact
ERRORS = {
    "mass 0.9": robot._replace(m=0.9 * robot.m), "mass 1.1": robot._replace(m=1.1 * robot.m),
    "inertia 0.75": robot._replace(theta_V=0.75 * robot.theta_V, theta_S=0.75 * robot.theta_S),
    "inertia 2": robot._replace(theta_V=2 * robot.theta_V, theta_S=2 * robot.theta_S),
    "contact 0.8": contact._replace(c_cont=0.8 * contact.c_cont, d_cont=0.8 * contact.d_cont),
    "contact 1.2": contact._replace(c_cont=1.2 * contact.c_cont, d_cont=1.2 * contact.d_cont),
}
wrong = {"nominal": runs["FULL"][0]}
for name, part in ERRORS.items():
    biped = nominal.biped._replace(**{"robot" if name.split()[0] != "contact" else "contact": part})
    wrong[name] = run(walk, FULL, nominal._replace(biped=biped))[0]

keys = ["phi_V", "dphi_V", "dphi_S", "z_V", "z_S", "v_V", "v_S"]
base = rmse(wrong["nominal"], walk)
rows = []
for name, mean in wrong.items():
    e = rmse(mean, walk)
    drift = abs(mean[-1, 2] - walk.truth.x_V[-1, 2])
    rough = np.sqrt(np.mean(np.diff(mean[:, 3], 2) ** 2))
    rows.append([name, *(e[k] if name == "nominal" else f"{e[k] / base[k]:.2f}×" for k in keys),
                 1e3 * drift, 1e6 * rough])
table(["estimator model", *keys, "|y_V error| at 6 s [mm]", "dphi_V roughness [µrad/s]"], rows)

# %%
fig, ax = plt.subplots(1, 2, figsize=(13, 3.4))
for name, c in (("nominal", "k"), ("inertia 2", "C3"), ("contact 0.8", "C0")):
    ax[0].plot(t, wrong[name][:, 3], c, lw=0.8, label=name)
    ax[1].plot(t, 1e3 * (wrong[name][:, 2] - walk.truth.x_V[:, 2]), c, lw=0.8, label=name)
ax[0].plot(t, walk.truth.x_V[:, 3], color="0.5", lw=1.5, alpha=0.5, label="truth")
ax[0].set_xlim(3.0, 4.5)
ax[0].set_ylabel("dphi_V [rad/s]")
ax[1].set_ylabel("y_V error [mm]")
for a in ax:
    a.set_xlabel("t [s]")
    a.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# The first row holds the RMSE of the nominal model; the others are ratios to it. The thesis saw
# "minor changes" in simulation and noted that doubling the inertia gave a larger drift of y_V but
# a smoother phi_V rate; the last two columns measure exactly those two effects:

# %%
drift = lambda name: abs(wrong[name][-1, 2] - walk.truth.x_V[-1, 2])
rough = lambda name: np.sqrt(np.mean(np.diff(wrong[name][:, 3], 2) ** 2))
print(f"inertia x2: y_V drift {drift('inertia 2') / drift('nominal'):.2f} x nominal, "
      f"dphi_V roughness {rough('inertia 2') / rough('nominal'):.2f} x nominal")

# %% [markdown]
# ## 4. Pushes (thesis 4.3)
#
# The sample log `push_x_75` has a 75 N half-sine push along x_I at the COM at t = 4 s, for
# 0.15 s. The thesis asks two things of the estimator: the disturbance must be visible in the
# estimated state, so that the planner can react, and the filter must stay stable and return to
# its usual behaviour afterwards. With the truth, both become numbers: the peak rate during the
# push against the true peak, and the error during the push against the error before it.

# %%
lg = LOGS["push_x_75"]
ts = seconds(lg)
TP = 4.0
during, before = (ts >= TP) & (ts < TP + 0.5), (ts >= 1.0) & (ts < TP)
push = run(lg, FULL)[0]
rows = []
for plane, i in (("V", 0), ("S", 6)):
    e_in, e_out = rmse(push, lg, window=during), rmse(push, lg, window=before)
    rows.append([plane, np.abs(truth12(lg)[during, i + 3]).max(), np.abs(push[during, i + 3]).max(),
                 e_out[f"dphi_{plane}"], e_in[f"dphi_{plane}"],
                 e_out[f"v_{plane}"], e_in[f"v_{plane}"],
                 e_out[f"z_{plane}"], e_in[f"z_{plane}"]])
table(["plane", "peak abs(dphi) truth [rad/s]", "peak abs(dphi) estimate", "dphi RMSE before",
       "push + 0.5 s", "v RMSE before", "push + 0.5 s", "z RMSE before", "push + 0.5 s"], rows)

fig, ax = plt.subplots(1, 3, figsize=(15, 3.4))
ax[0].plot(ts, lg.truth.external_force[:, 0], "k")
ax[0].set_ylabel("true push F_x [N]")
ax[1].plot(ts, truth12(lg)[:, 9], "k", lw=1, label="truth dphi_S")
ax[1].plot(ts, push[:, 9], "C1", lw=0.8, label="estimate dphi_S")
ax[1].plot(ts, push[:, 3], "C0", lw=0.8, label="estimate dphi_V")
ax[1].set_ylabel("[rad/s]")
ax[2].plot(ts, lg.truth.x_S[:, 5], "k", lw=1, label="truth dx_S")
ax[2].plot(ts, push[:, 11], "C2", lw=0.8, label="estimate dx_S")
ax[2].set_ylabel("[m/s]")
for a in ax:
    a.set_xlim(TP - 1.0, TP + 1.5)
    a.set_xlabel("t [s]")
for a in ax[1:]:
    a.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 5. The board (thesis 4.3, fig. 4.15)
#
# On the real robot the thesis laid a board, about 4 cm thick, across LOLA's path and walked over
# it as in sec. 4.2. It saw the disturbance in both planes, and the states back to their usual
# course shortly after the obstacle (fig. 4.15, the estimated COM height, disturbed at t ≈ 7 s).
# Without a truth it could not say how large the error was.
#
# The sample log `board` is the `board` scenario, 10 s long: the same walk with an 8 cm foot lift,
# and a 4 cm board lying across the path from x = 1.86 to 3.06 m. The simulator's height
# controller raises each foot that lands on the board and logs the raise as
# `foot_height_correction`, the input of eq. 3.40/3.41. T stays at the planned flat-ground
# foothold, so the true COM height keeps to its plan on the board as on the floor (within 2 mm):
# any change in the estimated height is an error of the estimate. The estimator is told nothing
# about the board; its contact model keeps the ground at z_I = 0. Both models run on the programs
# compiled above, the 5000 steps in two pieces.

# %%
from jaxest.sim.gait import scenario

board = io.read_log(DATA / "board.mcap", require_truth=True)
tb = seconds(board)
B = scenario(board.scenario)[1]                  # the board: height, start x0 and length in I
raised = board.foot_height_correction            # (T, 2) [m], right and left foot
k_up, k_down = np.flatnonzero((raised > 0).any(axis=1))[[0, -1]]
T_UP, T_DOWN = tb[k_up], tb[k_down]
x_com = board.truth.com_position[:, 0]
print(f"board from x = {B.board_x0:.2f} to {B.board_x0 + B.board_length:.2f} m, "
      f"{100 * B.board_height:.0f} cm high; the first foot swings onto it at {T_UP:.2f} s "
      f"(true COM at x = {x_com[k_up]:.2f} m), the last lands back on the floor at {T_DOWN:.2f} s "
      f"(x = {x_com[k_down]:.2f} m)")
# the log walks onto the whole board and off it again, with both feet
assert x_com[k_up] < B.board_x0 and x_com[-1] > B.board_x0 + B.board_length
assert np.allclose(raised.max(axis=0), B.board_height) and not raised[-1].any()

before_board = (tb >= 1.0) & (tb < T_UP)
on_board, after_board = (tb >= T_UP) & (tb <= T_DOWN), tb > T_DOWN
gamma = pipeline.params_from_log(board, "SIM", FULL).gamma
com_z = jax.jit(jax.vmap(lambda x, u: E.com_estimate(x, u, gamma)[0][2]))   # eq. 3.42
over = {}
for name, config in (("KON", FULL), ("KMS", KMS)):
    mean, _, steps = run(board, config)
    over[name] = mean, np.asarray(com_z(mean, steps.u))

rows = []
for name, (mean, cz) in over.items():
    err = mean[:, :12] - truth12(board)
    ez = cz - board.truth.com_position[:, 2]
    for label, w in ((f"before, 1–{T_UP:.1f} s", before_board), ("on the board", on_board),
                     (f"after, {T_DOWN:.1f}–{tb[-1]:.0f} s", after_board)):
        e = rmse(mean, board, window=w)
        rows.append([name, label, *(1e3 * np.abs(a[w]).max() for a in (err[:, 1], err[:, 7], ez)),
                     1e3 * e["phi_V"], 1e3 * e["phi_S"], e["dphi_V"], e["dphi_S"],
                     e["v_V"], e["v_S"]])
table(["model (z_full)", "window", "max abs z_V error [mm]", "z_S [mm]", "COM z [mm]",
       "phi_V RMSE [mrad]", "phi_S [mrad]", "dphi_V RMSE [rad/s]", "dphi_S", "dy_V RMSE [m/s]",
       "dx_S"], rows)

err = over["KON"][0][:, :12] - truth12(board)
z_err = np.abs(err[:, [1, 7]]).max(axis=1)       # the larger of the two planes' height errors
normal = z_err[before_board].max()
out = np.flatnonzero(z_err > normal)
print(f"KON: the height error exceeds its largest value before the board ({1e3 * normal:.1f} mm) "
      f"from {tb[out[0]]:.2f} to {tb[out[-1]]:.2f} s; "
      f"largest inclination error over the log {1e3 * np.abs(err[:, [0, 6]]).max():.2f} mrad")
# KON: millimetres on the floor before and after, centimetres (but bounded) on the board
assert z_err[before_board | after_board].max() < 2e-3
assert 1e-2 < z_err[on_board].max() < 0.1
assert np.abs(err[:, [0, 6]]).max() < 3e-3

# %%
fig, ax = plt.subplots(2, 2, figsize=(13, 6.4), sharex=True)
mean, cz = over["KON"]
ax[0, 0].plot(tb, 1e3 * board.truth.com_position[:, 2], "k", lw=1, label="truth")
ax[0, 0].plot(tb, 1e3 * cz, "C0", lw=0.8, label="KON")
ax[0, 0].set_ylabel("COM height r_COM,z [mm]")
ax[0, 0].set_title("COM height (fig. 4.15); grey: foot height corrections")
lift = ax[0, 0].twinx()
for i, ls in ((0, "--"), (1, ":")):
    lift.plot(tb, 1e3 * raised[:, i], color="0.55", ls=ls, lw=0.8)
lift.set_ylabel("foot height correction [mm]")
ax[0, 1].plot(tb, 1e3 * err[:, 1], "C0", lw=0.8, label="z_V error, KON")
ax[0, 1].plot(tb, 1e3 * err[:, 7], "C3", lw=0.8, label="z_S error, KON")
ax[0, 1].set_ylabel("[mm]")
for a, i, plane in ((ax[1, 0], 0, "V"), (ax[1, 1], 6, "S")):
    a.plot(tb, 1e3 * truth12(board)[:, i], "k", lw=1, label="truth")
    for name, c in (("KON", "C0"), ("KMS", "C3")):
        a.plot(tb, 1e3 * over[name][0][:, i], c, lw=0.7, label=name)
    a.set_ylabel(f"phi_{plane} [mrad]")
    a.set_xlabel("t [s]")
for a in ax.flat:
    a.axvspan(T_UP, T_DOWN, color="0.93", zorder=0)
    a.set_xlim(T_UP - 1.0, tb[-1])
    a.legend(fontsize=7, loc="upper left")
fig.tight_layout()
plt.show()

# %% [markdown]
# The thesis's verdict holds: the board shows in both planes, and the estimate returns to its
# usual course once the robot is off it. The truth adds what fig. 4.15 could not show: the
# disturbance is an error of the estimate, not a motion of the robot. The true COM height keeps
# its planned course over the board, while KON's estimate rises by up to about 6 cm (z_S by up to
# 8 cm, z_V by 4 cm) from 5.7 s, when the first foot on the board becomes the stance foot, until
# 8.4 s, when the last foot has left it (it lands on the floor at 8.8 s). Meanwhile its rate
# errors triple and its horizontal-velocity errors grow from below 1 mm/s to 0.1-0.2 m/s. Its
# contact model has no board: the ground stays at z_I = 0 while the height corrections raise
# the feet by 4 cm. The inclinations are untouched (RMSE about 0.5 mrad in every window, both
# models). KMS, without a contact model, keeps its rate error on the board, but its heights drift
# anyway (by 0.3 m before the board and 1.2 m at the end, sec. 2), so the board cannot be seen in
# them.

# %% [markdown]
# ## 6. The external-force extension (thesis ch. 5)
#
# The thesis proposes an unknown horizontal force at the COM as an extra state. With
# `EstimatorConfig.thesis(external_force=True)` the state gains (F_y, F_x) in I, a random walk
# of 20 N per step, and the force enters both planes' dynamics. The truth knows the push, so
# the force estimate, which the filter was never told about, can be graded, and so can what the
# extra state does to the other states during the push.

# %%
forced = run(lg, FORCE)[0]
F_est, F_true = forced[:, 13], lg.truth.external_force[:, 0]     # state 12: F_y, 13: F_x
e0, e1 = rmse(push, lg, window=during), rmse(forced, lg, window=during)
table(["", "value"], [
    ["true peak F_x [N]", F_true.max()],
    ["estimated peak F_x [N]", F_est[during].max()],
    ["force RMSE, push + 0.5 s [N]", float(np.sqrt(np.mean((F_est - F_true)[during] ** 2)))],
    ["force estimate std while walking before the push [N]", float(np.std(F_est[before]))],
    ["dphi_S RMSE during the push, without / with the force state",
     f"{e0['dphi_S']:.3g} / {e1['dphi_S']:.3g}"],
    ["dx_S RMSE during the push, without / with", f"{e0['v_S']:.3g} / {e1['v_S']:.3g}"],
    ["phi_S RMSE over the log, without / with",
     f"{rmse(push, lg)['phi_S']:.3g} / {rmse(forced, lg)['phi_S']:.3g}"],
])
fig, ax = plt.subplots(figsize=(7, 3.2))
ax.plot(ts, F_true, "k", lw=1, label="true push")
ax.plot(ts, F_est, "C3", lw=0.8, label="estimated external force F_x")
ax.plot(ts, forced[:, 12], "C0", lw=0.6, label="estimated F_y")
ax.set_xlim(TP - 1.0, TP + 1.5)
ax.set_xlabel("t [s]")
ax.set_ylabel("[N]")
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Summary
#
# Every number above comes from one seeded simulation per log, so the tables reproduce exactly
# on a rerun (`python data/make_samples.py` regenerates the sample logs). What they add to the
# thesis's chapter 4:
#
# * z_acc: the rank deficit and the linear growth of trace(P) are confirmed, and the truth shows
#   the growth lies in the unobservable positions, not in the states the controller uses.
# * KMS versus KON: the error of each state and the lag and smoothing of the rate, side by side.
# * Parameter errors: the change of every error as a ratio to the nominal model.
# * Pushes and the external-force state: peaks, errors during the disturbance, and how well the
#   proposed force state recovers a push it was never told about.
# * The board: the disturbance of fig. 4.15 is an error of the estimate (centimetres of height
#   on a robot whose true COM height does not change), and it is gone once both feet are back on
#   the floor.

# %%
print(f"notebook ran in {time.perf_counter() - T_START:.0f} s")
