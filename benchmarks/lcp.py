"""Lemke's method against quantecon's numba-compiled ``lcp_lemke`` on the shared LCP problems.

    .venv/bin/python benchmarks/lcp.py          (quantecon from `pip install -e .[bench]`)

Per family and size: problems solved (judged only by the residual against the original M and q,
max|min(z, Mz + q)| <= 1e-8 (1 + max|q|)), false successes (a solver's success flag on a bad
residual), and the median time per problem, cold; then warm-started icap against cold quantecon on
stepping sequences built from the DART contact LCPs (the structure of the synthesis LCPs).
Targets: 100 % solved and no false successes; cold time within 5x of quantecon at n >= 40; warm
time on stepping sequences below quantecon's cold time.
"""

from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

# isort: split

import json
import time
from collections import defaultdict

import numpy as np

import solver
from solver.lcp import MAX_DENSE_SIZE, lcp_residual

from _common import pin_one_core, shared_data, target
from support.lcp_files import fc2d_to_lcp, read_dart_lcps, read_siconos_fc2d, read_siconos_lcp
from support.lcp_sequences import perturbed_sequence  # the same stepping sequences as the tests

LCP = shared_data() / "lcp"
INFEASIBLE = {"lcp_Pang_isolated_sol_perturbed.dat", "drake_infeasible_1x1"}


def problems():
    """(family, name, M, q) for every problem that has a solution or is known to have none."""
    for p in sorted((LCP / "siconos" / "lcp").glob("*.dat")):
        M, q = read_siconos_lcp(p)
        yield "siconos-lcp", p.name, M, q
    for p in json.loads((LCP / "small_known" / "problems.json").read_text()):
        yield "small-known", p["name"], np.array(p["M"], float), np.array(p["q"], float)
    for k in (1, 2, 3):
        for i, (M, q) in enumerate(read_dart_lcps(LCP / "dart" / f"ct{k}A.txt", LCP / "dart" / f"ct{k}b.txt")):
            yield f"dart-{k}contact", f"ct{k}[{i}]", M, q
    for p in sorted((LCP / "siconos" / "fc2d").glob("*.dat")):
        W, q, mu = read_siconos_fc2d(p)
        if 3 * len(mu) > MAX_DENSE_SIZE:
            continue
        M, qq = fc2d_to_lcp(W, q, mu)
        yield "fc2d", p.name, (M.toarray() if hasattr(M, "toarray") else M), qq


def coupled_contacts(three, one, rng, count=10):
    """Contact LCPs of 10 contacts, as in the synthesis with 10 active contacts: three 3-contact and one
    1-contact DART problems side by side, their normal/friction blocks coupled by a shared PSD term
    (the compliant hand couples contacts through shared joints, eq. 5)."""
    out = []
    for k in range(count):
        parts = [
            three[3 * k % len(three)],
            three[(3 * k + 1) % len(three)],
            three[(3 * k + 2) % len(three)],
            one[k % len(one)],
        ]
        n = sum(len(q) for _, q in parts)
        M, q = np.zeros((n, n)), np.zeros(n)
        contact_rows = []
        o = 0
        for Mk, qk in parts:
            m = len(qk)
            M[o : o + m, o : o + m], q[o : o + m] = Mk, qk
            contact_rows += list(range(o, o + 9 * m // 10))
            o += m
        S = rng.normal(size=(len(contact_rows), 6))
        scale = 0.05 * np.abs(M).max() / len(contact_rows)
        M[np.ix_(contact_rows, contact_rows)] += scale * (S @ S.T)
        out.append((M, q, contact_rows))
    return out


def timed(fn, min_time=0.02):
    """Median seconds per call of fn over repeats filling about min_time (at least 3)."""
    times = []
    t_start = time.perf_counter()
    while len(times) < 3 or (time.perf_counter() - t_start < min_time and len(times) < 200):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def cold_survey(lcp_lemke):
    """Every shared problem, cold, icap against quantecon: {(family, size bucket): counts and times}."""
    rows = defaultdict(lambda: dict(n=set(), count=0, ours_ok=0, qe_ok=0, ours_false=0, qe_false=0, ours_t=[], qe_t=[]))
    for family, name, M, q in problems():
        n = len(q)
        bucket = "n<40" if n < 40 else "n>=40"
        row = rows[(family, bucket)]
        row["n"].add(n)
        row["count"] += 1
        tol = 1e-8 * (1 + np.abs(q).max())
        t_ours, res = timed(lambda: solver.lemke(M, q))
        t_qe, qres = timed(lambda: lcp_lemke(M, q, max_iter=10 * n + 100 if n > 40 else 10**6))
        ours_good = lcp_residual(M, q, res.z) <= tol
        qe_good = lcp_residual(M, q, qres.z) <= tol
        expect_solution = name not in INFEASIBLE
        row["ours_ok"] += ours_good if expect_solution else not res.success
        row["qe_ok"] += qe_good if expect_solution else not qres.success
        row["ours_false"] += bool(res.success and not ours_good)
        row["qe_false"] += bool(qres.success and not qe_good)
        row["ours_t"].append(t_ours)
        row["qe_t"].append(t_qe)
    return rows


def report_cold(rows):
    """The cold survey's table, totals, per-problem ratios at n >= 40 and its TARGET lines."""
    print(
        f"{'family':14s} {'sizes':>10s} {'probs':>5s} | {'icap ok':>7s} {'false':>5s} | "
        f"{'qe ok':>6s} {'false':>5s} | {'icap ms':>8s} {'qe ms':>8s} {'ratio':>6s}"
    )
    total = dict(count=0, ours_ok=0, qe_ok=0, ours_false=0, qe_false=0)
    for (family, _bucket), r in sorted(rows.items()):
        ns = sorted(r["n"])
        t_o, t_q = np.median(r["ours_t"]) * 1e3, np.median(r["qe_t"]) * 1e3
        print(
            f"{family:14s} {f'{ns[0]}-{ns[-1]}':>10s} {r['count']:5d} | {r['ours_ok']:7d} {r['ours_false']:5d} | "
            f"{r['qe_ok']:6d} {r['qe_false']:5d} | {t_o:8.3f} {t_q:8.3f} {t_o / t_q:6.2f}"
        )
        for k in total:
            total[k] += r[k]
    print(
        f"all: icap solved/answered {total['ours_ok']}/{total['count']} with {total['ours_false']} false "
        f"successes; quantecon {total['qe_ok']}/{total['count']} with {total['qe_false']} false successes"
    )
    big = [(t_o, t_q) for (f, b), r in rows.items() if b == "n>=40" for t_o, t_q in zip(r["ours_t"], r["qe_t"])]
    ratios = np.array([a / b for a, b in big])
    for (f, b), r in sorted(rows.items()):
        if b == "n>=40":
            print(
                f"  {f}: per-problem ratios icap/quantecon at n >= 40: "
                + ", ".join(f"{a / q:.2f}" for a, q in zip(r["ours_t"], r["qe_t"]))
            )
    print(
        f"cold, n >= 40: median time ratio icap/quantecon = {np.median(ratios):.2f}, worst {ratios.max():.2f} "
        f"over {len(ratios)} problems (target <= 5)"
    )
    target("lcp_solved_fraction", f"{total['ours_ok']}/{total['count']}", "all", total["ours_ok"] == total["count"])
    target("lcp_false_successes", total["ours_false"], "0", total["ours_false"] == 0)
    target("lcp_cold_time_ratio_n40_median", f"{np.median(ratios):.2f}", "<=5", np.median(ratios) <= 5)


def stepping(lcp_lemke):
    """Stepping sequences: warm-started icap vs cold quantecon (and cold icap) on the same LCPs."""
    rng = np.random.default_rng(7)
    families = {
        f"dart-{k}contact": [
            (M, q, None) for M, q in read_dart_lcps(LCP / "dart" / f"ct{k}A.txt", LCP / "dart" / f"ct{k}b.txt")[:40]
        ]
        for k in (1, 2, 3)
    }
    families["coupled-10contact"] = coupled_contacts(
        [p[:2] for p in families["dart-3contact"]], [p[:2] for p in families["dart-1contact"]], rng
    )
    for family, base in families.items():
        t_warm, t_cold, t_qe, piv_w, piv_c, ok = [], [], [], 0, 0, 0
        for M0, q0, rows in base:
            basis = solver.lemke(M0, q0)
            for M, q in perturbed_sequence(M0, q0, rng, steps=10, size=1e-3, rows=rows):
                tw, rw = timed(lambda: solver.lemke(M, q, warm_start=basis))
                tc, rc = timed(lambda: solver.lemke(M, q))
                tq, _ = timed(lambda: lcp_lemke(M, q))
                t_warm.append(tw), t_cold.append(tc), t_qe.append(tq)
                piv_w += rw.nit
                piv_c += rc.nit
                ok += rw.success
                basis = rw
        tw, tc, tq = (np.median(t) * 1e3 for t in (t_warm, t_cold, t_qe))
        print(
            f"stepping {family} (n={len(base[0][1])}, {len(t_warm)} steps, {ok} solved warm): warm icap {tw:.3f} ms "
            f"({piv_w} pivots), cold icap {tc:.3f} ms ({piv_c} pivots), cold quantecon {tq:.3f} ms; "
            f"ratio warm icap/cold quantecon = {tw / tq:.2f} (target < 1)"
        )
        target(f"lcp_warm_ratio_{family}", f"{tw / tq:.2f}", "<1", tw / tq < 1)


def main():
    from quantecon.optimize import lcp_lemke

    pin_one_core()
    lcp_lemke(np.eye(2), -np.ones(2))  # numba compilation, not timed
    report_cold(cold_survey(lcp_lemke))
    stepping(lcp_lemke)


if __name__ == "__main__":
    main()
