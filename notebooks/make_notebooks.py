"""Write the research notebooks of this folder, without outputs.

    python notebooks/make_notebooks.py      # rewrites notebooks/*.ipynb

The cells live here, as text, so that a review reads a plain diff and the committed
notebooks never carry outputs. ``tests/test_notebooks.py`` checks that the committed
``.ipynb`` files are exactly what this script writes, and executes each of them. To change
a notebook, edit its cells below and run the script (or edit it in Jupyter and move the
change here).
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent

# The first code cell of every notebook: the repository root (where data/ lies, found from the
# working directory, which is notebooks/ under Jupyter and under the test), the output folder
# (JAXEST_NOTEBOOK_OUT if set, else a new temporary folder) and inline figures.
SETUP = '''\
%matplotlib inline
import os, tempfile, time
from pathlib import Path

import numpy as np
import matplotlib.pyplot as plt
from IPython.display import Markdown, display

ROOT = next(p for p in (Path.cwd(), *Path.cwd().parents) if (p / "data" / "walk.mcap").is_file())
DATA = ROOT / "data"
OUT = Path(os.environ.get("JAXEST_NOTEBOOK_OUT") or tempfile.mkdtemp(prefix="jaxest-nb-"))
OUT.mkdir(parents=True, exist_ok=True)


def table(header, rows, fmt="{:.3g}"):
    """Show rows as a Markdown table (numbers formatted with fmt)."""
    cell = lambda v: fmt.format(v) if isinstance(v, (float, np.floating)) else str(v)
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    display(Markdown("\\n".join(lines)))


T_START = time.perf_counter()
print("repository:", ROOT, "| outputs go to:", OUT)'''

# --------------------------------------------------------------------------------------------
QUICKSTART = [
("md", """\
# Quick start: simulate, filter, plot, compare with truth

This notebook walks through the main job of **jaxest** in Python:

1. simulate a short walk of the humanoid LOLA with the 3-D simulator, which records the true
   state next to the sensors;
2. write it as a log (LOG_FORMAT.md, MCAP) and read it back, as one would read a log of the
   real robot;
3. filter it with jaxest's default estimator: the thesis's joint two-plane EKF with modelled
   contact (KON), measured by the IMU's own inclinations, rates and accelerations, with the
   ground under each foot and an external force as states (`EstimatorConfig.thesis()` is the
   thesis's configuration: the integrated IMU accelerations z_full and its SIM presets);
4. compare every state with the truth, beside a trivial reference (the raw IMU, zero, the plan);
5. draw the thesis's figure types.

The state has two planes of six entries each, in the planning frame T:
`x_V = (phi_V, z_V, y_V, dphi_V, dz_V, dy_V)` (front view, YZ plane) and
`x_S = (phi_S, z_S, x_S, dphi_S, dz_S, dx_S)` (side view, XZ plane), in rad, m, rad/s and m/s.

Run time: about 40 s on two cores, almost all of it XLA compiling the simulator and the filter
once. The command-line equivalent of this notebook is `jaxest demo`."""),
("code", SETUP),
("code", """\
import jax
import jaxest                                   # turns on float64 for the whole process
from jaxest import io, pipeline, plots, synthetic
from jaxest.biped import estimator as E
from jaxest.biped import simulate as S"""),
("md", """\
## 1. Simulate

`simulate_scenario` runs a named scenario of thesis chapter 4 (`walk`: one second standing,
then walking straight at 0.5 m/s). The simulator is a single rigid body in 3-D with eight
sole-corner contacts, its own equations and a foot-tilt controller; the estimator's planar
models never see it, so the estimator is not graded on its own assumptions. Sensors: a 200 Hz
IMU with noise, bias, structural vibration and a random yaw, and 1 kHz ankle force sensors.

Three seconds are enough here: one standing, two walking (2.5 steps)."""),
("code", """\
t0 = time.perf_counter()
sim = jax.device_get(S.simulate_scenario("walk", seed=7, duration=3.0))
print(f"simulated in {time.perf_counter() - t0:.1f} s (first call: compilation included)")
print("plan steps:", sim.t_plan.shape[0], "| IMU samples:", sim.t_imu.shape[0],
      "| force-sensor samples:", sim.t_ft.shape[0])
print("truth:", {k: v.shape for k, v in sim.truth.items()})
print("Newton converged at every sub-step:", bool(np.all(sim.info["converged"])))"""),
("md", """\
## 2. Write the log and read it back

`synthetic.write_simulated` writes the run as an MCAP log with `/plan`, `/imu`, `/ft/*` and
`/truth`. `io.read_log` is the reader for any log, real or simulated: it checks the contract and
aligns every sensor to the 500 Hz plan steps (the masks say which steps received a sample)."""),
("code", """\
path = OUT / "walk_3s.mcap"
synthetic.write_simulated(path, sim, "walk", seed=7)
log = io.read_log(path, require_truth=True)
print(f"{path.name}: {path.stat().st_size / 1e6:.2f} MB, {log.t.shape[0]} steps of "
      f"{1e3 * np.median(log.dt):.0f} ms, source={log.source!r}, scenario={log.scenario!r}")
print(f"steps with an IMU sample: {log.imu_mask.mean():.0%} (200 Hz in a 500 Hz loop)")
print("stance switches at t =", np.round(log.t[log.switch] - log.t[0], 2), "s")"""),
("md", """\
## 3. Filter

An `EstimatorConfig` fixes the variant. `EstimatorConfig()` is jaxest's default estimator:
the thesis's KON model (implicit Euler solved by Newton's method, because the contact law's
friction mode at -3.5e4 1/s makes explicit Euler diverge at 2 ms) measured by the IMU's own
inclinations, rates and accelerations, with the ground height under each foot and an external
force as states; `EstimatorConfig.thesis()` is the thesis's configuration (z_full, tables
F.5/F.6). `pipeline` turns a log into the filter's `Steps`, the estimator's parameters (robot
from the log's metadata, contact from table F.2) and the preset noise. `estimate_steps`
filters a batch of logs with one compiled program."""),
("code", """\
config = E.EstimatorConfig()
source = pipeline.source_preset(log)                # "SIM": the log says source=sim
steps = pipeline.steps_from_log(log, config)
params = pipeline.params_from_log(log, source, config)
noise = pipeline.noise_for(source, config)

t0 = time.perf_counter()
est, = pipeline.estimate_steps([steps], [params], noise, config)
print(f"filtered {log.t.shape[0]} steps in {time.perf_counter() - t0:.1f} s (compilation included)")
print("estimate:", est.mean.shape, "| Newton iterations per step: max", int(est.iterations.max()),
      "| all converged:", bool(est.converged.all()))
print(f"log-likelihood per observed component: {est.log_likelihood.sum() / est.dof.sum():.3f}")"""),
("md", """\
The same in one call, as `jaxest filter` runs it (`jaxest.filter_log`: the log's own preset,
`estimator=`, `params=` and any `EstimatorConfig` field as options). Its `.frame()` is the
estimate as a pandas DataFrame: time index `t` [s], one named column per state, variance, COM
coordinate and health figure (units: `docs/bring_your_own_robot.md`); `jaxest.load_estimate`
reads the same table from a file that `jaxest filter` wrote."""),
("code", """\
run = jaxest.filter_log(path)
print("largest difference to the step-by-step estimate:",
      np.abs(run.estimate.mean - est.mean).max())
df = run.frame()
df[["z_V", "z_S", "dz_V", "dz_S", "com_z", "nis"]].describe()"""),
("md", """\
## 4. Compare with the truth

`pipeline.truth_errors` gives every state's RMSE over the whole log against `/truth`
(`jaxest.evaluation`), for the filter and for a trivial reference that needs no filter: the raw
IMU for the inclinations and their rates, zero for the heights and velocities (T sits at the
stance foot), the plan's own odometry for the horizontal positions and the COM."""),
("code", """\
from jaxest import evaluation

err = pipeline.truth_errors(est, steps, log)
rows = []
for key in evaluation.STATES:
    r = err.table[key]
    rows.append([key, r["unit"], r["rmse"], r["reference"], r["reference_rmse"],
                 r["rmse"] / r["reference_rmse"]])
table(["state", "unit", "filter RMSE", "reference", "reference RMSE", "filter / reference"],
      rows)"""),
("md", """\
The filter halves the inclination error of the IMU's own angle, takes the rate error to a third
of the gyro's, keeps the height within a millimetre and its rate well below the true rate's
own size. The horizontal positions follow the plan's odometry, which nothing but the plan
measures.

The time series show the same, with the measurement in grey and the truth in black:"""),
("code", """\
t = log.t - log.t[0]
tv, ts = log.truth.x_V, log.truth.x_S
phi_meas, dphi_meas = np.asarray(steps.u.imu.phi), np.asarray(steps.u.imu.dphi)
m = est.mean
fig, ax = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True)
ax[0, 0].plot(t, phi_meas[:, 1], color="0.65", lw=0.8, label="IMU (held at 500 Hz)")
ax[0, 0].plot(t, ts[:, 0], "k", lw=1, label="truth")
ax[0, 0].plot(t, m[:, 6], "C0", lw=1, label="estimate")
ax[0, 0].set_ylabel("phi_S [rad]")
ax[0, 1].plot(t, dphi_meas[:, 1], color="0.65", lw=0.6, label="gyro")
ax[0, 1].plot(t, ts[:, 3], "k", lw=1, label="truth")
ax[0, 1].plot(t, m[:, 9], "C1", lw=1, label="estimate")
ax[0, 1].set_ylabel("dphi_S [rad/s]")
ax[1, 0].plot(t, 1e3 * (m[:, 1] - tv[:, 1]), "C0", lw=1, label="z_V error")
ax[1, 0].plot(t, 1e3 * (m[:, 7] - ts[:, 1]), "C3", lw=1, label="z_S error")
ax[1, 0].set_ylabel("height error [mm]")
ax[1, 1].plot(t, ts[:, 5], "k", lw=1, label="truth dx_S")
ax[1, 1].plot(t, m[:, 11], "C2", lw=1, label="estimate dx_S")
ax[1, 1].set_ylabel("horizontal velocity [m/s]")
for a in ax.flat:
    a.legend(fontsize=8)
for a in ax[1]:
    a.set_xlabel("t [s]")
fig.tight_layout()
plt.show()

dt = float(np.median(log.dt))
lag_meas = plots.phase_lag(m[:, 9], dphi_meas[:, 1], dt)
lag_true = plots.phase_lag(m[:, 9], ts[:, 3], dt)
print(f"rate estimate dphi_S lags the gyro by {1e3 * lag_meas:.0f} ms and the truth by "
      f"{1e3 * lag_true:.0f} ms (cross-correlation, jaxest.plots.phase_lag)")"""),
("md", """\
The covariance is the filter's own error estimate: by eq. 4.1, trace(P) is the expected squared
error. With the truth, that claim can be checked state by state: the filter's standard deviation
sqrt(P_ii) (its median over the log) against the actual RMSE."""),
("code", """\
truth = np.concatenate([tv, ts], axis=1)
names = [f"{q}_{p}" for p in "VS" for q in ("phi", "z", "y" if p == "V" else "x", "dphi", "dz",
                                              "dy" if p == "V" else "dx")]
std = np.sqrt(np.median(est.P_diag[:, :12], axis=0))  # the 12 plane states (then force, ground)
rmse = np.sqrt(np.mean((m[:, :12] - truth) ** 2, axis=0))
table(["state", "filter std sqrt(P_ii)", "actual RMSE", "std / RMSE"],
      [[n, s, r, s / r] for n, s, r in zip(names, std, rmse)])

fig, ax = plt.subplots(1, 2, figsize=(12, 3.2), sharey=True)
for a, (plane, sl) in zip(ax, (("V", slice(0, 6)), ("S", slice(6, 12)))):
    a.semilogy(t, est.P_diag[:, sl].sum(axis=1), "C0", label=f"trace(P_{plane})")
    a.semilogy(t, ((m[:, sl] - truth[:, sl]) ** 2).sum(axis=1), "C3", lw=0.6,
               label="squared error (truth)")
    a.set_xlabel("t [s]")
    a.legend(fontsize=8)
fig.tight_layout()
plt.show()"""),
("md", """\
Nothing measures the horizontal positions (only the plan moves them), so their variance grows
slowly without bound, as it should; the other states settle. The standard deviations are
within a factor of a few of the actual errors for the angles, rates and heights: jaxest's
presets are the sensors' own noise levels, where the thesis's hand-tuned ones made the filter
one to three orders of magnitude more pessimistic than it was. Fitting Q and R to data is the
subject of `02_tuning.ipynb`."""),
("md", """\
## 5. The thesis's figure types, from an estimate file

`pipeline.write_outputs` writes `/estimate` (and `/filter_health`) per LOG_FORMAT.md, as
`jaxest filter` does; `plots.plot_estimate` draws the panels of `jaxest plot` from that file:
inclination against the IMU (fig. 4.4), the rate and its lag (fig. 4.5), trace(P) (fig. 4.1/4.2)
and the COM (figs. 4.6/4.7), with the truth where the log has it. It writes a PNG."""),
("code", """\
from IPython.display import Image

est_path = OUT / "walk_3s_estimate.mcap"
pipeline.write_outputs(est_path, log, est)
lags = plots.plot_estimate(est_path, OUT / "walk_3s.png", log_path=path)
print("phase lags of the rate estimate behind the gyro [s]:", lags)
display(Image(filename=str(OUT / "walk_3s.png"), width=900))"""),
("md", """\
`plots.plot_estimate_figure(est_path, log=path)` returns the same figure as a matplotlib
`Figure` instead (or draws it into 3 x 2 axes of one's own, `axes=`), to show or change it here.

## Where next

* `02_tuning.ipynb` fits Q and R by gradient descent through this filter.
* `03_thesis_chapter4.ipynb` repeats the thesis's chapter 4 (KMS versus KON, z_acc versus
  z_full, parameter errors, pushes, the board, the external-force extension) with the truth.
* On the command line: `jaxest simulate`, `jaxest filter`, `jaxest plot`, `jaxest evaluate`."""),
("code", """\
print(f"notebook ran in {time.perf_counter() - T_START:.0f} s")"""),
]

# --------------------------------------------------------------------------------------------
TUNING = [
("md", """\
# Tuning Q and R by gradient descent

The thesis tuned the process and measurement noise covariances Q and R by hand, found that
"very difficult", needed different values for simulation and for the robot, and could judge the
result only by eye (thesis ch. 4). Here they are fitted by gradient descent: `jax.grad` goes
through the whole `lax.scan` filter, `vmap` runs a batch of logs at once, and optax's Adam takes
the steps. This notebook

1. cuts four short walking windows out of the sample logs in `data/`: three for training, one
   held out;
2. parameterises Q and R (log-diagonal, one block per plane) with `tuning.biped_parameterization`;
3. minimises the innovation negative log-likelihood (`tuning.nll_objective`), which needs no
   truth and so works on real logs too, and draws the loss curves;
4. compares the filter before and after on all four windows with the truth, and writes the
   parameter file that `jaxest filter --params` reads.

Speed: the fit uses the thesis's explicit Euler transition (table F.3, `theta = 0`), whose
gradient compiles about three times faster than the implicit Newton step of the default filter.
The fitted Q and R belong to that transition, so the comparison below uses it too. A real fit
would run a few hundred steps (`jaxest tune ... --steps 200`); 20 steps on 1 s windows keep
this notebook to about a minute, most of it compilation."""),
("code", SETUP),
("code", """\
import jax
import jax.numpy as jnp
import jaxest
import tuning
from jaxest import io, pipeline
from jaxest.biped import estimator as E
from jaxest.core.theta import ThetaConfig"""),
("md", """\
## 1. Data: four windows of walking, with truth

Each window is 500 filter steps (1 s). The push log's window contains its 75 N push at
t = 4 s. `Steps` is a plain PyTree with time as the leading axis, so a window is a slice; the
same slice of `/truth` grades it."""),
("code", """\
default = E.EstimatorConfig.thesis()
config = E.EstimatorConfig.thesis(theta=ThetaConfig(theta=0.0, solver=default.theta.solver,
                                                    tol=default.theta.tol,
                                                    max_iter=default.theta.max_iter))
WINDOWS = {  # log: start [s]; the last one is held out
    "walk": 1.5, "curve": 1.5, "push_x_75": 3.6, "step_in_place": 1.5,
}
N = 500
logs, windows, params, truth = {}, {}, {}, {}
for name, start in WINDOWS.items():
    lg = io.read_log(DATA / f"{name}.mcap", require_truth=True)
    k0 = int(np.searchsorted(lg.t - lg.t[0], start))
    cut = lambda tree: jax.tree_util.tree_map(lambda a: a[k0:k0 + N], tree)
    T = lg.t.shape[0]  # the log's per-step arrays and its truth, cut to the window
    logs[name] = lg._replace(truth=cut(lg.truth), **{
        k: v[k0:k0 + N] for k, v in lg._asdict().items()
        if isinstance(v, np.ndarray) and v.shape[:1] == (T,)})
    windows[name] = cut(pipeline.steps_from_log(lg, config))
    params[name] = pipeline.params_from_log(lg, "SIM", config)
    truth[name] = np.concatenate([logs[name].truth.x_V, logs[name].truth.x_S], axis=1)
TRAIN, HELD_OUT = list(WINDOWS)[:3], list(WINDOWS)[3:]
batch = lambda names: tuning.make_batch([windows[n] for n in names], [params[n] for n in names],
                                        truth=[truth[n] for n in names])
train, val = batch(TRAIN), batch(HELD_OUT)
print("train:", TRAIN, train.steps.z.shape, "| held out:", HELD_OUT, val.steps.z.shape)"""),
("md", """\
## 2. What is fitted

`biped_parameterization` maps an unconstrained vector `theta` to Q and R. Here both are
diagonal in log space (any real theta gives a valid covariance), block-diagonal over the two
planes, started at the thesis's SIM presets (tables F.5/F.6). Cholesky factors, shared plane
blocks, bounds, frozen entries, P0 and model parameters such as the contact stiffness are
options of the same function."""),
("code", """\
noise0 = E.noise_preset("SIM", config)
param = tuning.biped_parameterization(config, noise0, params[TRAIN[0]])
theta0 = param.init()
n_fit = sum(np.size(a) for a in jax.tree_util.tree_leaves(theta0))
print(f"{n_fit} parameters: diag Q ({config.n}) and diag R ({config.m})")
problem = tuning.Problem(E.make_model(config), param, E.initial_belief)
objective = tuning.nll_objective(problem)   # nats per observed measurement component"""),
("md", """\
## 3. Fit

`tuning.fit` runs Adam with a warmup and a cosine schedule and global-norm clipping; it
evaluates the held-out window every fourth step and keeps the parameters with the best held-out
loss. The first step includes the compilation of the gradient."""),
("code", """\
grad_norms = []
fit_config = tuning.FitConfig(steps=20, learning_rate=0.2, warmup_steps=2, eval_every=4)
t0 = time.perf_counter()
res = tuning.fit(objective, theta0, train, val, fit_config, trainable=param.trainable(),
                 project=param.project,
                 callback=lambda step, info: grad_norms.append(info["grad_norm"]))
print(f"fit: {time.perf_counter() - t0:.0f} s; first step {res.step_time[0]:.0f} s (compilation), "
      f"then {1e3 * np.median(res.step_time[1:]):.0f} ms per step for {len(TRAIN)} x {N} steps")
print(f"train loss {res.initial_train_loss:.4f} -> {res.final_train_loss:.4f}, held out "
      f"{res.initial_val_loss:.4f} -> {res.final_val_loss:.4f} (best at step {res.best_step})")"""),
("code", """\
fig, ax = plt.subplots(1, 3, figsize=(14, 3.4))
ax[0].plot(res.train_loss, "C0.-", label="train (3 windows)")
ax[0].plot(res.val_step, res.val_loss, "C3o-", label="held out")
ax[0].set_xlabel("optimiser step")
ax[0].set_ylabel("NLL [nats per component]")
ax[0].legend()
ax[1].semilogy(grad_norms, "C2.-")
ax[1].set_xlabel("optimiser step")
ax[1].set_ylabel("gradient norm (before clipping)")
ax[2].plot([float(tuning.schedule(fit_config)(s)) for s in range(fit_config.steps)], "k.-")
ax[2].set_xlabel("optimiser step")
ax[2].set_ylabel("learning rate")
fig.tight_layout()
plt.show()"""),
("md", """\
Both curves still fall after 20 steps: this is a demonstration, not a converged fit. What moved?
The ratio of fitted to preset variance, per entry (a factor of 1 = unchanged):"""),
("code", """\
noise1 = param.noise(res.theta)
states = ["phi", "z", "y|x", "dphi", "dz", "dy|dx"]
q_ratio = np.diagonal(noise1.Q) / np.diagonal(noise0.Q)
r_ratio = np.diagonal(noise1.R) / np.diagonal(noise0.R)
fig, ax = plt.subplots(1, 2, figsize=(13, 3.2), sharey=True)
x = np.arange(6)
for a, ratio, title in ((ax[0], q_ratio, "Q (process noise)"),
                        (ax[1], r_ratio, "R (measurement noise, z_full)")):
    a.bar(x - 0.2, ratio[:6], 0.4, label="front plane V")
    a.bar(x + 0.2, ratio[6:], 0.4, label="side plane S")
    a.axhline(1.0, color="k", lw=0.8)
    a.set_yscale("log")
    a.set_xticks(x, states)
    a.set_title(title)
ax[0].set_ylabel("fitted / preset variance")
ax[0].legend()
fig.tight_layout()
plt.show()"""),
("md", """\
## 4. Before and after, with the truth

The filter runs on all four windows twice, with the presets and with the fitted Q and R
(`pipeline.estimate_steps`, one compiled program for both). Three questions:

* **Likelihood**: the objective itself, per window (the held-out window was never trained on).
* **Calibration**: does the filter know its own error? For a calibrated filter the mean of
  e_i^2 / P_ii over time is 1 for every state i; above 1 it is over-confident, below 1
  pessimistic. The table shows the geometric mean over the twelve states.
* **Accuracy**: the RMSE against the truth of the rate, the height and the horizontal velocity
  (`pipeline.truth_errors`)."""),
("code", """\
names = list(WINDOWS)
t0 = time.perf_counter()
before = pipeline.estimate_steps([windows[n] for n in names], [params[n] for n in names], noise0,
                                 config, chunk=N)
after = pipeline.estimate_steps([windows[n] for n in names], [params[n] for n in names], noise1,
                                config, chunk=N)
print(f"filtered 2 x {len(names)} windows in {time.perf_counter() - t0:.1f} s "
      f"(compilation included)")


def summary(est, name):
    nll = -est.log_likelihood.sum() / est.dof.sum()
    calib = np.exp(np.mean(np.log(np.mean((est.mean - truth[name]) ** 2 / est.P_diag, axis=0))))
    err = pipeline.truth_errors(est, windows[name], logs[name]).filter
    return nll, calib, err


rows = []
for i, n in enumerate(names):
    (nll0, c0, e0), (nll1, c1, e1) = summary(before[i], n), summary(after[i], n)
    role = "held out" if n in HELD_OUT else "train"
    rows.append([f"{n} ({role})", nll0, nll1, c0, c1, e0["dphi_S"], e1["dphi_S"], e0["z_S"],
                 e1["z_S"], e0["dx_S"], e1["dx_S"]])
table(["window", "NLL preset", "NLL fitted", "e²/P preset", "e²/P fitted", "dphi_S RMSE preset",
       "fitted", "z_S RMSE preset", "fitted", "dx_S RMSE preset", "fitted"], rows)"""),
("code", """\
i = names.index(HELD_OUT[0])
tt = np.arange(N) * 0.002
tr = truth[HELD_OUT[0]]
fig, ax = plt.subplots(1, 2, figsize=(13, 3.4))
ax[0].plot(tt, np.asarray(windows[HELD_OUT[0]].u.imu.dphi)[:, 1], color="0.7", lw=0.6, label="gyro")
ax[0].plot(tt, tr[:, 9], "k", lw=1, label="truth")
ax[0].plot(tt, before[i].mean[:, 9], "C0", lw=1, label="preset Q, R")
ax[0].plot(tt, after[i].mean[:, 9], "C3", lw=1, label="fitted Q, R")
ax[0].set_ylabel("dphi_S [rad/s]")
for est, c, lab in ((before[i], "C0", "preset"), (after[i], "C3", "fitted")):
    ax[1].semilogy(tt, np.sqrt(est.P_diag[:, 7]), c, lw=1, label=f"sqrt(P) z_S, {lab}")
    ax[1].semilogy(tt, np.abs(est.mean[:, 7] - tr[:, 7]), c, lw=0.5, alpha=0.6,
                   label=f"|error| z_S, {lab}")
for a in ax:
    a.set_xlabel(f"t - start [s] ({HELD_OUT[0]}, held out)")
    a.legend(fontsize=7)
fig.tight_layout()
plt.show()"""),
("code", """\
ho = names.index(HELD_OUT[0])
(nll0, c0, e0), (nll1, c1, e1) = summary(before[ho], HELD_OUT[0]), summary(after[ho], HELD_OUT[0])
print(f"held out: NLL {nll0:.3f} -> {nll1:.3f} nats per component; mean e^2/P {c0:.2g} -> {c1:.2g} "
      f"(1 = calibrated); RMSE ratio fitted/preset: "
      + ", ".join(f"{k} {e1[k] / e0[k]:.2f}" for k in ("phi_S", "dphi_S", "z_S", "dx_S")))"""),
("md", """\
How to read this: the likelihood rewards a filter whose innovations match the covariance it
predicts for them; it never sees the state error. So the NLL can fall, on the held-out window as
on the training windows, while the RMSE of some states rises, and while the state covariance
stays far from calibrated (e^2/P far below 1: the thesis's presets are very pessimistic, and
20 steps move a log-variance by a few units at most). When the truth is there (simulated logs),
`tuning.truth_objective` fits a weighted RMSE plus a NEES calibration term instead
(`jaxest tune --objective truth`), and `tuning.rate_objective` the thesis's own aim, a smooth
rate with a small lag; both plug into the same `tuning.fit`.

## 5. Save the fitted parameters

`tuning.save_params` writes the versioned JSON file that records the configuration, the data
and the losses; `jaxest filter LOG --params FILE --theta 0` and `pipeline.noise_for` read it."""),
("code", """\
from tuning import output

out = OUT / "tuned.json"
tuning.save_params(out, param, res.theta, config=output.estimator_config_dict(config, "SIM"),
                   train=TRAIN, val=HELD_OUT, objective="nll", result=res)
tuned = pipeline.load_params(out)
check = pipeline.noise_for("SIM", config, tuned)
print(out.name, "| fitted for", tuned["config"], "| steps:", tuned["fitted_on"]["steps"])
print("read back equal:", bool(np.allclose(np.diagonal(check.Q), np.diagonal(noise1.Q))
                               and np.allclose(np.diagonal(check.R), np.diagonal(noise1.R))))
print(f"notebook ran in {time.perf_counter() - T_START:.0f} s")"""),
]

# --------------------------------------------------------------------------------------------
CHAPTER4 = [
("md", """\
# Thesis chapter 4 with ground truth

Chapter 4 of the thesis compares four variants of the estimator (force-sensor model **KMS**
versus modelled contact **KON**, measurements **z_acc** versus **z_full**) and tests the chosen
one against parameter errors, pushes and a board on the floor. It had no ground truth, so every
verdict there is by eye on plots. Here the logs come from the 3-D simulator, which records the
true state, so each verdict becomes a number:

1. z_acc versus z_full: observability, trace(P), drift (sec. 4.1/4.2, `jaxest.findings`);
2. KMS versus KON (sec. 4.1/4.2);
3. robustness to parameter errors (sec. 4.3);
4. pushes (sec. 4.3);
5. the board (sec. 4.3, fig. 4.15);
6. the external-force extension the thesis proposes in ch. 5.

Every variant uses implicit Euler with Newton (the thesis's explicit Euler diverges on the stiff
contact law, see the README) and the thesis's SIM presets, on the sample logs of `data/` (6 s;
the board log 10 s), simulated by `data/make_samples.py`. Run time: about two minutes on two
cores, nearly all of it XLA compilation, once per estimator configuration."""),
("code", SETUP),
("code", """\
import jax
import jaxest
from jaxest import findings, io, pipeline, plots
from jaxest.biped import estimator as E
from jaxest.core import data as core_data
from jaxest.core import ekf
from jaxest.core.types import Gaussian

LOGS = {name: io.read_log(DATA / f"{name}.mcap", require_truth=True)
        for name in ("walk", "step_in_place", "push_x_75")}
T_LOG = LOGS["walk"].t.shape[0]              # 3000 steps = 6 s; the first second is standing
FULL = E.EstimatorConfig.thesis()            # KON, z_full: the thesis's final choice
ACC = E.EstimatorConfig.thesis(meas="ACC")
KMS = E.EstimatorConfig.thesis(model="KMS")
FORCE = E.EstimatorConfig.thesis(external_force=True)
print({k: f"{v.t.shape[0]} steps" for k, v in LOGS.items()})"""),
("md", """\
A small helper filters one log with the core filter, `jax.jit(jaxest.core.filter)`. This is
the call `jaxest.findings` makes, so for logs of the same length all of them share one
compiled program per configuration. A shorter log is padded with masked steps (pure
predictions, `core.data.stack_steps`) to that length, for the same reason, and a longer one
(the 10 s board log) is filtered in pieces of that length, each starting from the belief the
one before ended with: the filter is a scan, so this is exact. The RMSE helper
grades the estimate against `/truth`, per plane: inclination, rate, height, horizontal velocity
and horizontal position."""),
("code", """\
_filter = jax.jit(ekf.filter)
STATE = {"phi": 0, "z": 1, "pos": 2, "dphi": 3, "dz": 4, "v": 5}


def run(log, config, params=None):
    \"\"\"Filter one log; returns (mean (T, n), P diagonal (T, n), steps).\"\"\"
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
    \"\"\"{'phi_V': ..., 'phi_S': ...}: RMSE over the window, per plane.\"\"\"
    e = (mean[:, :12] - truth12(log))[window]
    return {f"{k}_{p}": float(np.sqrt(np.mean(e[:, STATE[k] + 6 * i] ** 2)))
            for k in keys for i, p in enumerate("VS")}


def seconds(log):
    return log.t - log.t[0]"""),
("md", """\
## 1. z_acc versus z_full (thesis 4.1/4.2)

The thesis found that with the raw IMU accelerations as measurements (z_acc) trace(P) grows
without bound, and that the linearised system at t = 5 s is not fully observable; with the
integrated accelerations (z_full, Z = I) trace(P) stays bounded. The horizontal position drifts
in both, because it acts on nothing in the dynamics. `jaxest.findings.measure` computes these
quantities; here on the stepping-in-place log, the thesis's long-term test case."""),
("code", """\
f = {meas: findings.measure(LOGS["step_in_place"], meas) for meas in ("FULL", "ACC")}
pair = lambda p: f"{p[0]:.1e} → {p[1]:.1e}"
table(["meas", "rank at 5 s (of 12)", "trace(P) 1 s", "3 s", "end", "d trace/dt [1/s]",
       "horiz. position error, first → last s [m]", "horiz. velocity error [m/s]", "z error [m]"],
      [[m, x.rank_5s, x.trace_1s, x.trace_3s, x.trace_end, x.trace_slope, pair(x.position_error),
        pair(x.velocity_error), pair(x.z_error)] for m, x in f.items()])"""),
("code", """\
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
table(["walk, RMSE over 6 s", *e["FULL"]], [[m, *e[m].values()] for m in e])"""),
("md", """\
The thesis's verdicts hold, now with numbers: under z_acc the linearisation has rank 10 of 12
(the two horizontal positions are unobservable) and trace(P) grows linearly, by the preset
process noise of the unobserved positions; under z_full trace(P) settles. The truth adds what
the thesis could not see: trace(P) under z_acc says nothing about the actual error, which stays
small, because the growth sits entirely in the two positions that nothing observes; and z_full's
horizontal position error grows over the log while its velocity error does not.

## 2. KMS versus KON (thesis 4.1/4.2)

KMS drives the single body with the measured ankle wrenches; KON models the ground contact. The
thesis reports strong drift of KMS's translational states, good rotational states with both,
and a KMS rate that follows the gyro almost unchanged (no smoothing, no lag), against about
40 ms of lag for KON on the real robot."""),
("code", """\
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
plt.show()"""),
("md", """\
The RMSE columns are against the truth; the last two compare the rate estimate with the gyro
it smooths. With the truth the comparison the thesis could only make on plots, and for the
rotational states only on the real robot, becomes a table: how far KMS's translational states
drift, how its rotational states compare with KON's, and what KON's smoothing of the rate costs
in lag.

## 3. Robustness to parameter errors (thesis 4.3)

The thesis ran the estimator with 0.9/1.1 times the robot mass, 0.75/2 times the inertias and
0.8/1.2 times the contact stiffness and damping. The estimator's parameters are a PyTree
(`EstimatorParams`), so a wrong model is a `_replace` away, on the same compiled program. The
truth stays the nominal robot."""),
("code", """\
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
table(["estimator model", *keys, "|y_V error| at 6 s [mm]", "dphi_V roughness [µrad/s]"], rows)"""),
("code", """\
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
plt.show()"""),
("md", """\
The first row holds the RMSE of the nominal model; the others are ratios to it. The thesis saw
"minor changes" in simulation and noted that doubling the inertia gave a larger drift of y_V but
a smoother phi_V rate; the last two columns measure exactly those two effects:"""),
("code", """\
drift = lambda name: abs(wrong[name][-1, 2] - walk.truth.x_V[-1, 2])
rough = lambda name: np.sqrt(np.mean(np.diff(wrong[name][:, 3], 2) ** 2))
print(f"inertia x2: y_V drift {drift('inertia 2') / drift('nominal'):.2f} x nominal, "
      f"dphi_V roughness {rough('inertia 2') / rough('nominal'):.2f} x nominal")"""),
("md", """\
## 4. Pushes (thesis 4.3)

The sample log `push_x_75` has a 75 N half-sine push along x_I at the COM at t = 4 s, for
0.15 s. The thesis asks two things of the estimator: the disturbance must be visible in the
estimated state, so that the planner can react, and the filter must stay stable and return to
its usual behaviour afterwards. With the truth, both become numbers: the peak rate during the
push against the true peak, and the error during the push against the error before it."""),
("code", """\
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
plt.show()"""),
("md", """\
## 5. The board (thesis 4.3, fig. 4.15)

On the real robot the thesis laid a board, about 4 cm thick, across LOLA's path and walked over
it as in sec. 4.2. It saw the disturbance in both planes, and the states back to their usual
course shortly after the obstacle (fig. 4.15, the estimated COM height, disturbed at t ≈ 7 s).
Without a truth it could not say how large the error was.

The sample log `board` is the `board` scenario, 10 s long: the same walk with an 8 cm foot lift,
and a 4 cm board lying across the path from x = 1.86 to 3.06 m. The simulator's height
controller raises each foot that lands on the board and logs the raise as
`foot_height_correction`, the input of eq. 3.40/3.41. T stays at the planned flat-ground
foothold, so the true COM height keeps to its plan on the board as on the floor (within 2 mm):
any change in the estimated height is an error of the estimate. The estimator is told nothing
about the board; its contact model keeps the ground at z_I = 0. Both models run on the programs
compiled above, the 5000 steps in two pieces."""),
("code", """\
from jaxest.biped.gait import scenario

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
assert np.abs(err[:, [0, 6]]).max() < 3e-3"""),
("code", """\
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
plt.show()"""),
("md", """\
The thesis's verdict holds: the board shows in both planes, and the estimate returns to its
usual course once the robot is off it. The truth adds what fig. 4.15 could not show: the
disturbance is an error of the estimate, not a motion of the robot. The true COM height keeps
its planned course over the board, while KON's estimate rises by up to about 6 cm (z_S by up to
8 cm, z_V by 4 cm) from 5.7 s, when the first foot on the board becomes the stance foot, until
8.4 s, when the last foot has left it (it lands on the floor at 8.8 s). Meanwhile its rate
errors triple and its horizontal-velocity errors grow from below 1 mm/s to 0.1-0.2 m/s. Its
contact model has no board: the ground stays at z_I = 0 while the height corrections raise
the feet by 4 cm. The inclinations are untouched (RMSE about 0.5 mrad in every window, both
models). KMS, without a contact model, keeps its rate error on the board, but its heights drift
anyway (by 0.3 m before the board and 1.2 m at the end, sec. 2), so the board cannot be seen in
them."""),
("md", """\
## 6. The external-force extension (thesis ch. 5)

The thesis proposes an unknown horizontal force at the COM as an extra state. With
`EstimatorConfig.thesis(external_force=True)` the state gains (F_y, F_x) in I, a random walk of 20 N
per step, and the force enters both planes' dynamics. The truth knows the push, so the force
estimate, which the filter was never told about, can be graded, and so can what the extra state
does to the other states during the push."""),
("code", """\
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
plt.show()"""),
("md", """\
## Summary

Every number above comes from one seeded simulation per log, so the tables reproduce exactly
on a rerun (`python data/make_samples.py` regenerates the sample logs). What they add to the
thesis's chapter 4:

* z_acc: the rank deficit and the linear growth of trace(P) are confirmed, and the truth shows
  the growth lies in the unobservable positions, not in the states the controller uses.
* KMS versus KON: the error of each state and the lag and smoothing of the rate, side by side.
* Parameter errors: the change of every error as a ratio to the nominal model.
* Pushes and the external-force state: peaks, errors during the disturbance, and how well the
  proposed force state recovers a push it was never told about.
* The board: the disturbance of fig. 4.15 is an error of the estimate (centimetres of height
  on a robot whose true COM height does not change), and it is gone once both feet are back on
  the floor."""),
("code", """\
print(f"notebook ran in {time.perf_counter() - T_START:.0f} s")"""),
]

NOTEBOOKS = {
    "01_quickstart.ipynb": QUICKSTART,
    "02_tuning.ipynb": TUNING,
    "03_thesis_chapter4.ipynb": CHAPTER4,
}


def build(cells: list[tuple[str, str]], stem: str) -> nbformat.NotebookNode:
    """A notebook of the given cells, without outputs, with deterministic cell ids."""
    nb = nbformat.v4.new_notebook()
    nb.metadata = {
        "kernelspec": {"display_name": "Python 3 (ipykernel)", "language": "python",
                       "name": "python3"},
        "language_info": {"name": "python"},
    }
    for i, (kind, text) in enumerate(cells):
        make = nbformat.v4.new_markdown_cell if kind == "md" else nbformat.v4.new_code_cell
        nb.cells.append(make(text, id=f"{stem}-{i:02d}"))
    nbformat.validate(nb)
    return nb


def render(name: str) -> str:
    """The text of notebook ``name`` as this script writes it."""
    return nbformat.writes(build(NOTEBOOKS[name], Path(name).stem.split("_")[0])) + "\n"


def main(folder: Path = HERE) -> None:
    for name in NOTEBOOKS:
        (folder / name).write_text(render(name), encoding="utf-8")
        print("wrote", folder / name)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
