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
# # Tuning Q and R by gradient descent
#
# The thesis tuned the process and measurement noise covariances Q and R by hand, found that
# "very difficult", needed different values for simulation and for the robot, and could judge the
# result only by eye (thesis ch. 4). Here they are fitted by gradient descent: `jax.grad` goes
# through the whole `lax.scan` filter, `vmap` runs a batch of logs at once, and optax's Adam takes
# the steps. This notebook
#
# 1. cuts four short walking windows out of the sample logs in `data/`: three for training, one
#    held out;
# 2. parameterises Q and R (log-diagonal, one block per plane) with `tuning.biped_parameterization`;
# 3. minimises the innovation negative log-likelihood (`tuning.nll_objective`), which needs no
#    truth and so works on real logs too, and draws the loss curves;
# 4. compares the filter before and after on all four windows with the truth, and writes the
#    parameter file that `jaxest filter --params` reads.
#
# Speed: the fit uses the thesis's explicit Euler transition (table F.3, `theta = 0`), whose
# gradient compiles about three times faster than the implicit Newton step of the default filter.
# The fitted Q and R belong to that transition, so the comparison below uses it too. A real fit
# would run a few hundred steps (`jaxest tune ... --steps 200`); 20 steps on 1 s windows keep
# this notebook to about a minute, most of it compilation.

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
import jaxest  # noqa: F401  (float64)
import tuning
from jaxest import io, pipeline
from jaxest.biped import estimator as E
from jaxest.core.theta import ThetaConfig

# %% [markdown]
# ## 1. Data: four windows of walking, with truth
#
# Each window is 500 filter steps (1 s). The push log's window contains its 75 N push at
# t = 4 s. `Steps` is a plain PyTree with time as the leading axis, so a window is a slice; the
# same slice of `/truth` grades it.

# %%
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
print("train:", TRAIN, train.steps.z.shape, "| held out:", HELD_OUT, val.steps.z.shape)

# %% [markdown]
# ## 2. What is fitted
#
# `biped_parameterization` maps an unconstrained vector `theta` to Q and R. Here both are
# diagonal in log space (any real theta gives a valid covariance), block-diagonal over the two
# planes, started at the thesis's SIM presets (tables F.5/F.6). Cholesky factors, shared plane
# blocks, bounds, frozen entries, P0 and model parameters such as the contact stiffness are
# options of the same function.

# %%
noise0 = E.noise_preset("SIM", config)
param = tuning.biped_parameterization(config, noise0, params[TRAIN[0]])
theta0 = param.init()
n_fit = sum(np.size(a) for a in jax.tree_util.tree_leaves(theta0))
print(f"{n_fit} parameters: diag Q ({config.n}) and diag R ({config.m})")
problem = tuning.Problem(E.make_model(config), param, E.initial_belief)
objective = tuning.nll_objective(problem)   # nats per observed measurement component

# %% [markdown]
# ## 3. Fit
#
# `tuning.fit` runs Adam with a warmup and a cosine schedule and global-norm clipping; it
# evaluates the held-out window every fourth step and keeps the parameters with the best held-out
# loss. The first step includes the compilation of the gradient.

# %%
grad_norms = []
fit_config = tuning.FitConfig(steps=20, learning_rate=0.2, warmup_steps=2, eval_every=4)
t0 = time.perf_counter()
res = tuning.fit(objective, theta0, train, val, fit_config, trainable=param.trainable(),
                 project=param.project,
                 callback=lambda step, info: grad_norms.append(info["grad_norm"]))
print(f"fit: {time.perf_counter() - t0:.0f} s; first step {res.step_time[0]:.0f} s (compilation), "
      f"then {1e3 * np.median(res.step_time[1:]):.0f} ms per step for {len(TRAIN)} x {N} steps")
print(f"train loss {res.initial_train_loss:.4f} -> {res.final_train_loss:.4f}, held out "
      f"{res.initial_val_loss:.4f} -> {res.final_val_loss:.4f} (best at step {res.best_step})")

# %%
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
plt.show()

# %% [markdown]
# Both curves still fall after 20 steps: this is a demonstration, not a converged fit. What moved?
# The ratio of fitted to preset variance, per entry (a factor of 1 = unchanged):

# %%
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
plt.show()

# %% [markdown]
# ## 4. Before and after, with the truth
#
# The filter runs on all four windows twice, with the presets and with the fitted Q and R
# (`pipeline.estimate_steps`, one compiled program for both). Three questions:
#
# * **Likelihood**: the objective itself, per window (the held-out window was never trained on).
# * **Calibration**: does the filter know its own error? For a calibrated filter the mean of
#   e_i^2 / P_ii over time is 1 for every state i; above 1 it is over-confident, below 1
#   pessimistic. The table shows the geometric mean over the twelve states.
# * **Accuracy**: the RMSE against the truth of the rate, the height and the horizontal velocity
#   (`pipeline.truth_errors`).

# %%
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
       "fitted", "z_S RMSE preset", "fitted", "dx_S RMSE preset", "fitted"], rows)

# %%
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
plt.show()

# %%
ho = names.index(HELD_OUT[0])
(nll0, c0, e0), (nll1, c1, e1) = summary(before[ho], HELD_OUT[0]), summary(after[ho], HELD_OUT[0])
print(f"held out: NLL {nll0:.3f} -> {nll1:.3f} nats per component; mean e^2/P {c0:.2g} -> {c1:.2g} "
      f"(1 = calibrated); RMSE ratio fitted/preset: "
      + ", ".join(f"{k} {e1[k] / e0[k]:.2f}" for k in ("phi_S", "dphi_S", "z_S", "dx_S")))

# %% [markdown]
# How to read this: the likelihood rewards a filter whose innovations match the covariance it
# predicts for them; it never sees the state error. So the NLL can fall, on the held-out window as
# on the training windows, while the RMSE of some states rises, and while the state covariance
# stays far from calibrated (e^2/P far below 1: the thesis's presets are very pessimistic, and
# 20 steps move a log-variance by a few units at most). When the truth is there (simulated logs),
# `tuning.truth_objective` fits a weighted RMSE plus a NEES calibration term instead
# (`jaxest tune --objective truth`), and `tuning.rate_objective` the thesis's own aim, a smooth
# rate with a small lag; both plug into the same `tuning.fit`.
#
# ## 5. Save the fitted parameters
#
# `tuning.save_params` writes the versioned JSON file that records the configuration, the data
# and the losses; `jaxest filter LOG --params FILE --theta 0` and `pipeline.noise_for` read it.

# %%
from tuning import output

out = OUT / "tuned.json"
tuning.save_params(out, param, res.theta, config=output.estimator_config_dict(config, "SIM"),
                   train=TRAIN, val=HELD_OUT, objective="nll", result=res)
tuned = pipeline.load_params(out)
check = pipeline.noise_for("SIM", config, tuned)
print(out.name, "| fitted for", tuned["config"], "| steps:", tuned["fitted_on"]["steps"])
print("read back equal:", bool(np.allclose(np.diagonal(check.Q), np.diagonal(noise1.Q))
                               and np.allclose(np.diagonal(check.R), np.diagonal(noise1.R))))
print(f"notebook ran in {time.perf_counter() - T_START:.0f} s")
