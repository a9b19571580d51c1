"""Same-session peers of surgforge-guidance: scikit-learn's GaussianMixture fit and the `gmr`
package's batch prediction. Pinned versions: scikit-learn 1.9.1, gmr 2.0.3, numpy 2.4.6.

    python guidance_peer.py fit SAMPLES.npy K [--n-init 1]     sklearn fit; JSON on stdout
    python guidance_peer.py gmr MODEL.json QUERIES.npy OUT.npy [--runs 5] [--cov-out COV.npy --cov-rows 16]
        gmr.GMM(...).predict(range(6), X) on a surgforge model file (inputs = dims 0..6, the rest out);
        median batch time; predictions (and, with --cov-out, the conditional covariances of the
        first rows, from condition(...).to_mvn()) saved for comparison.

Same settings as FitParams' defaults: covariance_type='full', tol=1e-3, reg_covar=1e-6,
max_iter=100, init_params='kmeans', n_init=1. Times are wall clock; threadpoolctl's BLAS/OpenMP
thread counts are reported with them.
"""
import argparse
import json
import time

import numpy as np


def threads():
    try:
        from threadpoolctl import threadpool_info

        return [(i["user_api"], i["num_threads"]) for i in threadpool_info()]
    except Exception:  # noqa: BLE001 - informational only
        return []


def fit(args):
    from sklearn.mixture import GaussianMixture

    x = np.load(args.samples)
    gm = GaussianMixture(
        n_components=args.k, covariance_type="full", tol=1e-3, reg_covar=1e-6, max_iter=100,
        n_init=args.n_init, init_params="kmeans", random_state=args.seed,
    )
    t = time.perf_counter()
    gm.fit(x)
    s = time.perf_counter() - t
    print(json.dumps({
        "impl": "sklearn", "n": int(x.shape[0]), "d": int(x.shape[1]), "k": args.k, "seconds": s,
        "iterations": int(gm.n_iter_), "converged": bool(gm.converged_),
        "mean_log_likelihood": float(gm.score(x)), "bic": float(gm.bic(x)), "threads": threads(),
    }))


def gmr_predict(args):
    from gmr import GMM

    with open(args.model) as f:
        m = json.load(f)
    d = len(m["dimensions"])
    k = len(m["priors"])
    means = np.array(m["means"], dtype=np.float64).reshape(k, d)
    covs = np.array(m["covariances"], dtype=np.float64).reshape(k, d, d)
    g = GMM(n_components=k, priors=np.array(m["priors"]), means=means, covariances=covs)
    x = np.load(args.queries)
    inputs = np.arange(x.shape[1])
    times = []
    for _ in range(args.runs):
        t = time.perf_counter()
        y = g.predict(inputs, x)
        times.append(time.perf_counter() - t)
    np.save(args.out, y)
    if args.cov_out:
        covs_out = [g.condition(inputs, x[i]).to_mvn().covariance for i in range(min(args.cov_rows, len(x)))]
        np.save(args.cov_out, np.array(covs_out))
    one = []
    for i in range(min(200, len(x))):
        t = time.perf_counter()
        g.predict(inputs, x[i : i + 1])
        one.append(time.perf_counter() - t)
    med = float(np.median(times))
    print(json.dumps({
        "impl": "gmr", "queries": int(len(x)), "k": k, "batch_seconds_median": med,
        "batch_seconds": times, "predictions_per_second": len(x) / med,
        "single_query_seconds_median": float(np.median(one)), "threads": threads(),
    }))


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit")
    f.add_argument("samples")
    f.add_argument("k", type=int)
    f.add_argument("--n-init", type=int, default=1)
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(run=fit)
    g = sub.add_parser("gmr")
    g.add_argument("model")
    g.add_argument("queries")
    g.add_argument("out")
    g.add_argument("--runs", type=int, default=5)
    g.add_argument("--cov-out")
    g.add_argument("--cov-rows", type=int, default=16)
    g.set_defaults(run=gmr_predict)
    a = p.parse_args()
    a.run(a)


if __name__ == "__main__":
    main()
