"""GPy 1.13.2 side of `dressflow-bench mrd`: the HSI2020 recipe on demonstration 3.

Reads the training arrays and GPy's initial q(X), Z, lengthscales from the golden JSON (so
both sides start from the same point), runs the four phases, times one bound+gradient
evaluation at the trained point, and the per-sample latency of the `nn` and `paper`
cross-view predictions on demonstration 1. Prints one JSON object on stdout.

Usage: python gpy_mrd.py GOLDEN_JSON DEMO1_JOINTS_CSV [--trace] [--perturb K] [--refresh-fixed]
(--trace adds the bound at every evaluation of every phase, to compare optimiser paths;
--perturb K starts from GPy's initialisation with latent mean entry 7K, row-major, moved by
1e-12 of itself, and reports the training only: `dressflow-bench mrd --spread`;
--refresh-fixed re-evaluates every view at every evaluation, the exact bound that
dressflow's default trains, where stock GPy holds a view whose kernel and noise a phase
fixes, and reports the training only.)
"""
import json
import sys
import time

import numpy as np
from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
import GPy

SNR = (100.0, 50.0)
THRESHOLD = 0.05


def build(golden):
    y0 = np.array(golden["train"]["Y0"])
    y1 = np.array(golden["train"]["Y1"])
    init = golden["init"]
    ls = np.array(init["lengthscale"])
    kernels = [GPy.kern.RBF(ls.size, ARD=True, lengthscale=ls.copy()) for _ in range(2)]
    m = GPy.models.MRD([y0, y1], input_dim=ls.size, num_inducing=len(init["Z"]),
                       X=np.array(init["mu"]), X_variance=np.array(init["S"]), kernel=kernels)
    m.Z[:] = np.array(init["Z"])
    for b, y, snr in zip(m.bgplvms, (y0, y1), SNR):
        b.kern.variance = y.var()
        b.likelihood.variance = y.var() / snr
    m.optimizer_array = m.optimizer_array  # refresh every view (spec 3.6)
    return m, (y0, y1)


def refresh_fixed(m):
    """Makes paramz re-run every view's `parameters_changed` at every evaluation.

    `_trigger_params_changed` skips a child whose `is_fixed` is true, i.e. an MRD sub-model
    whose kernel and noise are all fixed (GPy unlinks X and Z from its sub-models): that
    view's bound term, KL share and q(X), Z gradients are then held while q(X) and Z move.
    Besides that skip, only the MRD's own `is_fixed` reads the sub-models' (and q(X) and Z
    keep it false), so reporting it false changes only the skip: their fixed parameters
    stay fixed and out of the optimiser.
    """
    for b in m.bgplvms:
        cls = b.__class__
        b.__class__ = type("Refreshed" + cls.__name__, (cls,),
                           {"is_fixed": property(lambda self: False)})


def fix_scale(b):
    b.kern.variance.fix()
    b.likelihood.variance.fix()


def phases(m):
    b0, b1 = m.bgplvms

    def snr_fixed():
        fix_scale(b0)
        fix_scale(b1)

    def view0_only():
        m.unfix()
        fix_scale(b0)
        b1.kern.fix()
        b1.likelihood.fix()

    def view1_only():
        m.unfix()
        b0.kern.fix()
        b0.likelihood.fix()
        fix_scale(b1)

    return [("snr_fixed", 6, snr_fixed), ("view0_only", 200, view0_only),
            ("view1_only", 200, view1_only), ("free", 200, m.unfix)]


def train(m, trace):
    report = []
    for name, budget, setup in phases(m):
        setup()
        bounds = []
        inner = m._objective_grads

        def counted(x):
            f, g = inner(x)
            bounds.append(-float(f))
            return f, g

        m._objective_grads = counted
        t0 = time.perf_counter()
        m.optimize(max_iters=budget)
        seconds = time.perf_counter() - t0
        del m._objective_grads
        entry = {"phase": name, "max_evaluations": budget, "evaluations": len(bounds),
                 "seconds": seconds, "bound_after": float(m.log_likelihood())}
        if trace:
            entry["bounds"] = bounds
        report.append(entry)
    m.unfix()
    return report


def eval_seconds(m, repeats=20):
    x = m.optimizer_array.copy()
    times = []
    for k in range(repeats):
        x[0] += 1e-9 * (-1) ** k  # defeat paramz's caches: a real new evaluation each time
        t0 = time.perf_counter()
        m._objective_grads(x)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def shared_dims(m):
    s = [b.kern.input_sensitivity() for b in m.bgplvms]
    s = [v / v.max() for v in s]
    on = [set(np.where(v > THRESHOLD)[0]) for v in s]
    return sorted(int(i) for i in on[0] & on[1]), sorted(int(i) for i in on[1] - on[0])


def predictions(m, y0, joints):
    mu = m.X.mean.values
    shared, private = shared_dims(m)
    nn_times, paper_times = [], []
    for y in joints:
        t0 = time.perf_counter()
        i = int(np.argmin(((y0 - y) ** 2).sum(1)))
        m.predict(mu[i:i + 1], Yindex=1)[0].mean()
        nn_times.append(time.perf_counter() - t0)

        t0 = time.perf_counter()
        x_star, _ = m.bgplvms[0].infer_newX(y[None, :], optimize=True)
        latent = x_star.mean.values.copy()
        j = int(np.argmin(((mu[:, shared] - latent[:, shared]) ** 2).sum(1)))
        latent[:, private] = mu[j, private]
        m.predict(latent, Yindex=1)[0].mean()
        paper_times.append(time.perf_counter() - t0)
    pct = lambda t, q: float(np.percentile(t, q))
    return {"nn_p50": pct(nn_times, 50), "nn_p99": pct(nn_times, 99),
            "paper_p50": pct(paper_times, 50), "paper_p99": pct(paper_times, 99),
            "samples": len(joints)}


def perturb(golden, k):
    """Latent mean entry 7k (row-major) of the initialisation times 1 + 1e-12."""
    mu = golden["init"]["mu"]
    row, col = divmod(7 * k % (len(mu) * len(mu[0])), len(mu[0]))
    mu[row][col] *= 1.0 + 1e-12


def main():
    golden = json.load(open(sys.argv[1]))
    joints = np.loadtxt(sys.argv[2], delimiter=",", skiprows=1)[:, 1:]
    trace = "--trace" in sys.argv
    start = int(sys.argv[sys.argv.index("--perturb") + 1]) if "--perturb" in sys.argv else None
    refresh = "--refresh-fixed" in sys.argv
    if start is not None:
        perturb(golden, start)
    np.random.seed(0)
    m, (y0, _) = build(golden)
    if refresh:
        refresh_fixed(m)
    t0 = time.perf_counter()
    report = train(m, trace)
    total = time.perf_counter() - t0
    if start is not None or refresh:
        json.dump({"train_seconds": total, "bound": float(m.log_likelihood()),
                   "evaluations": sum(p["evaluations"] for p in report), "phases": report},
                  sys.stdout)
        print()
        return
    out = {"gpy": GPy.__version__, "phases": report, "train_seconds": total,
           "evaluations": sum(p["evaluations"] for p in report),
           "bound": float(m.log_likelihood()), "eval_seconds": eval_seconds(m)}
    out["shared_dims"], out["private_whill_dims"] = shared_dims(m)
    # What numpy's loops dispatch to after NPY_DISABLE_CPU_FEATURES, which the bench sets
    # below the AVX-512 tier: the baseline's instructions, next to ours.
    out["numpy_simd"] = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    out.update(predictions(m, y0, joints))
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
