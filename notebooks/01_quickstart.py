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
# # Quick start: simulate, filter, plot, compare with truth
#
# This notebook walks through the main job of **jaxest** in Python:
#
# 1. simulate a short walk of the humanoid LOLA with the 3-D simulator, which records the true
#    state next to the sensors;
# 2. write it as a log (LOG_FORMAT.md, MCAP) and read it back, as one would read a log of the
#    real robot;
# 3. filter it with jaxest's default estimator: the thesis's joint two-plane EKF with modelled
#    contact (KON), measured by the IMU's own inclinations, rates and accelerations, with the
#    ground under each foot and an external force as states (`EstimatorConfig.thesis()` is the
#    thesis's configuration: the integrated IMU accelerations z_full and its SIM presets);
# 4. compare every state with the truth, beside a trivial reference (the raw IMU, zero, the plan);
# 5. draw the thesis's figure types.
#
# The state has two planes of six entries each, in the planning frame T:
# `x_V = (phi_V, z_V, y_V, dphi_V, dz_V, dy_V)` (front view, YZ plane) and
# `x_S = (phi_S, z_S, x_S, dphi_S, dz_S, dx_S)` (side view, XZ plane), in rad, m, rad/s and m/s.
#
# Run time: about 40 s on two cores, almost all of it XLA compiling the simulator and the filter
# once. The command-line equivalent of this notebook is `jaxest demo`.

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
import jax
import jaxest                                   # turns on float64 for the whole process
from jaxest import io, pipeline, plots, synthetic
from jaxest.biped import estimator as E
from jaxest.sim import simulate as S

# %% [markdown]
# ## 1. Simulate
#
# `simulate_scenario` runs a named scenario of thesis chapter 4 (`walk`: one second standing,
# then walking straight at 0.5 m/s). The simulator is a single rigid body in 3-D with eight
# sole-corner contacts, its own equations and a foot-tilt controller; the estimator's planar
# models never see it, so the estimator is not graded on its own assumptions. Sensors: a 200 Hz
# IMU with noise, bias, structural vibration and a random yaw, and 1 kHz ankle force sensors.
#
# Three seconds are enough here: one standing, two walking (2.5 steps).

# %%
t0 = time.perf_counter()
sim = jax.device_get(S.simulate_scenario("walk", seed=7, duration=3.0))
print(f"simulated in {time.perf_counter() - t0:.1f} s (first call: compilation included)")
print("plan steps:", sim.t_plan.shape[0], "| IMU samples:", sim.t_imu.shape[0],
      "| force-sensor samples:", sim.t_ft.shape[0])
print("truth:", {k: v.shape for k, v in sim.truth.items()})
print("Newton converged at every sub-step:", bool(np.all(sim.info["converged"])))

# %% [markdown]
# ## 2. Write the log and read it back
#
# `synthetic.write_simulated` writes the run as an MCAP log with `/plan`, `/imu`, `/ft/*` and
# `/truth`. `io.read_log` is the reader for any log, real or simulated: it checks the contract and
# aligns every sensor to the 500 Hz plan steps (the masks say which steps received a sample).

# %%
path = OUT / "walk_3s.mcap"
synthetic.write_simulated(path, sim, "walk", seed=7)
log = io.read_log(path, require_truth=True)
print(f"{path.name}: {path.stat().st_size / 1e6:.2f} MB, {log.t.shape[0]} steps of "
      f"{1e3 * np.median(log.dt):.0f} ms, source={log.source!r}, scenario={log.scenario!r}")
print(f"steps with an IMU sample: {log.imu_mask.mean():.0%} (200 Hz in a 500 Hz loop)")
print("stance switches at t =", np.round(log.t[log.switch] - log.t[0], 2), "s")

# %% [markdown]
# ## 3. Filter
#
# An `EstimatorConfig` fixes the variant. `EstimatorConfig()` is jaxest's default estimator:
# the thesis's KON model (implicit Euler solved by Newton's method, because the contact law's
# friction mode at -3.5e4 1/s makes explicit Euler diverge at 2 ms) measured by the IMU's own
# inclinations, rates and accelerations, with the ground height under each foot and an external
# force as states; `EstimatorConfig.thesis()` is the thesis's configuration (z_full, tables
# F.5/F.6). `pipeline` turns a log into the filter's `Steps`, the estimator's parameters (robot
# from the log's metadata, contact from table F.2) and the preset noise. `estimate_steps`
# filters a batch of logs with one compiled program.

# %%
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
print(f"log-likelihood per observed component: {est.log_likelihood.sum() / est.dof.sum():.3f}")

# %% [markdown]
# The same in one call, as `jaxest filter` runs it (`jaxest.filter_log`: the log's own preset,
# `estimator=`, `params=` and any `EstimatorConfig` field as options). Its `.frame()` is the
# estimate as a pandas DataFrame: time index `t` [s], one named column per state, variance, COM
# coordinate and health figure (units: `docs/bring_your_own_robot.md`); `jaxest.load_estimate`
# reads the same table from a file that `jaxest filter` wrote.

# %%
run = jaxest.filter_log(path)
print("largest difference to the step-by-step estimate:",
      np.abs(run.estimate.mean - est.mean).max())
df = run.frame()
df[["z_V", "z_S", "dz_V", "dz_S", "com_z", "nis"]].describe()

# %% [markdown]
# ## 4. Compare with the truth
#
# `pipeline.truth_errors` gives every state's RMSE over the whole log against `/truth`
# (`jaxest.evaluation`), for the filter and for a trivial reference that needs no filter: the raw
# IMU for the inclinations and their rates, zero for the heights and velocities (T sits at the
# stance foot), the plan's own odometry for the horizontal positions and the COM.

# %%
from jaxest import evaluation

err = pipeline.truth_errors(est, steps, log)
rows = []
for key in evaluation.STATES:
    r = err.table[key]
    rows.append([key, r["unit"], r["rmse"], r["reference"], r["reference_rmse"],
                 r["rmse"] / r["reference_rmse"]])
table(["state", "unit", "filter RMSE", "reference", "reference RMSE", "filter / reference"],
      rows)

# %% [markdown]
# The filter halves the inclination error of the IMU's own angle, takes the rate error to a third
# of the gyro's, keeps the height within a millimetre and its rate well below the true rate's
# own size. The horizontal positions follow the plan's odometry, which nothing but the plan
# measures.
#
# The time series show the same, with the measurement in grey and the truth in black:

# %%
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
      f"{1e3 * lag_true:.0f} ms (cross-correlation, jaxest.plots.phase_lag)")

# %% [markdown]
# The covariance is the filter's own error estimate: by eq. 4.1, trace(P) is the expected squared
# error. With the truth, that claim can be checked state by state: the filter's standard deviation
# sqrt(P_ii) (its median over the log) against the actual RMSE.

# %%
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
plt.show()

# %% [markdown]
# Nothing measures the horizontal positions (only the plan moves them), so their variance grows
# slowly without bound, as it should; the other states settle. The standard deviations are
# within a factor of a few of the actual errors for the angles, rates and heights: jaxest's
# presets are the sensors' own noise levels, where the thesis's hand-tuned ones made the filter
# one to three orders of magnitude more pessimistic than it was. Fitting Q and R to data is the
# subject of `02_tuning.ipynb`.

# %% [markdown]
# ## 5. The thesis's figure types, from an estimate file
#
# `pipeline.write_outputs` writes `/estimate` (and `/filter_health`) per LOG_FORMAT.md, as
# `jaxest filter` does; `plots.plot_estimate` draws the panels of `jaxest plot` from that file:
# inclination against the IMU (fig. 4.4), the rate and its lag (fig. 4.5), trace(P) (fig. 4.1/4.2)
# and the COM (figs. 4.6/4.7), with the truth where the log has it. It writes a PNG.

# %%
from IPython.display import Image

est_path = OUT / "walk_3s_estimate.mcap"
pipeline.write_outputs(est_path, log, est)
lags = plots.plot_estimate(est_path, OUT / "walk_3s.png", log_path=path)
print("phase lags of the rate estimate behind the gyro [s]:", lags)
display(Image(filename=str(OUT / "walk_3s.png"), width=900))

# %% [markdown]
# `plots.plot_estimate_figure(est_path, log=path)` returns the same figure as a matplotlib
# `Figure` instead (or draws it into 3 x 2 axes of one's own, `axes=`), to show or change it here.
#
# ## Where next
#
# * `02_tuning.ipynb` fits Q and R by gradient descent through this filter.
# * `03_thesis_chapter4.ipynb` repeats the thesis's chapter 4 (KMS versus KON, z_acc versus
#   z_full, parameter errors, pushes, the board, the external-force extension) with the truth.
# * On the command line: `jaxest simulate`, `jaxest filter`, `jaxest plot`, `jaxest evaluate`.

# %%
print(f"notebook ran in {time.perf_counter() - T_START:.0f} s")
