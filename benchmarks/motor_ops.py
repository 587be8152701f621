"""Throughput of batched motor operations against the clifford library and a dense NumPy einsum.

Run: ``python -m benchmarks.motor_ops`` (or ``make bench``). Measures, in one run on this machine:

- ``compose``: ``a @ b`` for N motors (float32, jitted), ``motor_from_pose`` and ``pose_from_motor``;
- the peers: clifford's ``MultiVector`` product, one pair at a time on a subset (how the paper's code
  multiplies), and ``np.einsum("ni,nj,ijk->nk")`` over the full 16x16x16 Cayley table on a subset.

Each jitted operation is compiled and warmed up first; the figure is the median over ``--repeats`` timed
calls (the best is printed too). Results are cross-checked against the einsum before timing. The last
line of output is one JSON object (``compose_per_s``, ``from_pose_per_s``, ``to_pose_per_s``,
``clifford_compose_per_s``, ``numpy_compose_per_s``, ``n``, ``device``, ``platform``).

``--quick``: a smoke run of the same code with :data:`QUICK`'s small sizes (explicit flags still win);
its figures are not benchmarks.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import cga
from cga import algebra

CHECK_ROWS = 1000  # motors cross-checked against the dense einsum before timing
CLIFFORD_CHECK_ROWS = 100  # clifford products cross-checked against ours
NUMPY_REPEATS = 3  # timed einsum calls (the median is reported)
BYTES_PER_PRODUCT = 3 * 8 * 4  # two float32 motors (8 coefficients) in, one out
# --quick (tests/benchmarks/test_quick.py): enough rows for both cross-checks, little else.
QUICK = {"n": 10 * CHECK_ROWS, "repeats": 3, "clifford_n": 2 * CLIFFORD_CHECK_ROWS, "numpy_n": 2 * CHECK_ROWS}


def _timed(fn, *args, repeats: int) -> tuple[float, float]:
    """(median, best) seconds of ``fn(*args)`` after one warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times)), float(np.min(times))


def _random_poses(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return (rng.normal(size=(n, 3)) * 20).astype(np.float32), (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)


def _parse(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10**6, help="batch size for the JAX operations")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per JAX operation")
    parser.add_argument("--clifford-n", type=int, default=20000, help="pairs multiplied one by one with clifford")
    parser.add_argument("--numpy-n", type=int, default=100000, help="pairs multiplied by the dense einsum")
    parser.add_argument("--lam", type=float, default=10.0, help="1D-Up radius for the pose conversions")
    parser.add_argument("--quick", action="store_true", help=f"smoke-run sizes {QUICK} (explicit flags win)")
    if parser.parse_known_args(argv)[0].quick:
        parser.set_defaults(**QUICK)
    args = parser.parse_args(argv)
    if args.n < CHECK_ROWS or args.clifford_n < CLIFFORD_CHECK_ROWS:
        parser.error(f"--n needs at least {CHECK_ROWS} and --clifford-n at least {CLIFFORD_CHECK_ROWS} (cross-checks)")
    return args


def main(argv=None) -> dict:
    """Runs the benchmark with command-line ``argv``; prints and returns the JSON object."""
    args = _parse(argv)
    n, lam = args.n, args.lam

    t1, q1 = _random_poses(n, 0)
    t2, q2 = _random_poses(n, 1)
    from_pose = jax.jit(lambda t, q: cga.motor_from_pose(t, q, lam))
    to_pose = jax.jit(lambda m: cga.pose_from_motor(m, lam))
    compose = jax.jit(lambda a, b: a @ b)
    a, b = from_pose(jnp.asarray(t1), jnp.asarray(q1)), from_pose(jnp.asarray(t2), jnp.asarray(q2))

    # Cross-check before timing: our composition equals the dense einsum over the full table.
    table = algebra.CAYLEY_TABLE.astype(np.float64)
    check = slice(0, CHECK_ROWS)
    a16 = np.asarray(a.to_multivector()[check], np.float64)
    b16 = np.asarray(b.to_multivector()[check], np.float64)
    dense = np.einsum("ni,nj,ijk->nk", a16, b16, table)
    np.testing.assert_allclose(np.asarray(compose(a, b).to_multivector()[check]), dense, atol=1e-5)

    results = {}
    for name, fn, fargs in (
        ("compose", compose, (a, b)),
        ("from_pose", from_pose, (jnp.asarray(t1), jnp.asarray(q1))),
        ("to_pose", to_pose, (a,)),
    ):
        median, best = _timed(fn, *fargs, repeats=args.repeats)
        results[f"{name}_per_s"] = n / median
        print(f"{name:>10}: {n / median:12.4g} motors/s (median of {args.repeats}; best {n / best:.4g}/s), N={n}")

    import clifford  # the test extra; imported late so a missing install fails only here

    layout, _ = clifford.Cl(4)
    order = [layout.bladeTupList.index(() if s == "1" else tuple(int(c) for c in s[1:])) for s in cga.BLADE_NAMES]
    k = args.clifford_n
    mv_a = [clifford.MultiVector(layout, _reorder(row, order)) for row in np.asarray(a.to_multivector()[:k], np.float64)]
    mv_b = [clifford.MultiVector(layout, _reorder(row, order)) for row in np.asarray(b.to_multivector()[:k], np.float64)]
    _ = mv_a[0] * mv_b[0]  # warm up (numba compiles the product on first use)
    start = time.perf_counter()
    products = [x * y for x, y in zip(mv_a, mv_b)]
    elapsed = time.perf_counter() - start
    results["clifford_compose_per_s"] = k / elapsed
    got = np.asarray([p.value for p in products[:CLIFFORD_CHECK_ROWS]])[:, order]
    np.testing.assert_allclose(got, np.asarray(compose(a, b).to_multivector()[:CLIFFORD_CHECK_ROWS]), atol=1e-5)
    print(f"  clifford: {k / elapsed:12.4g} products/s (one MultiVector pair at a time, {k} pairs)")

    m = args.numpy_n
    a16 = np.asarray(a.to_multivector()[:m], np.float32)
    b16 = np.asarray(b.to_multivector()[:m], np.float32)
    table32 = algebra.CAYLEY_TABLE.astype(np.float32)
    np.einsum("ni,nj,ijk->nk", a16[:10], b16[:10], table32)
    times = []
    for _ in range(NUMPY_REPEATS):
        start = time.perf_counter()
        np.einsum("ni,nj,ijk->nk", a16, b16, table32)
        times.append(time.perf_counter() - start)
    results["numpy_compose_per_s"] = m / float(np.median(times))
    print(f"     numpy: {results['numpy_compose_per_s']:12.4g} products/s (einsum over the 16x16x16 table, {m} pairs)")

    print(
        f"ratios: compose / clifford = {results['compose_per_s'] / results['clifford_compose_per_s']:.0f}x, "
        f"compose / numpy einsum = {results['compose_per_s'] / results['numpy_compose_per_s']:.0f}x; "
        f"compose moves {results['compose_per_s'] * BYTES_PER_PRODUCT / 1e9:.1f} GB/s ({BYTES_PER_PRODUCT} B per product)"
    )
    results.update(n=n, device=jax.devices()[0].device_kind, platform=jax.default_backend())
    print(json.dumps(results))
    return results


def _reorder(row: np.ndarray, order: list[int]) -> np.ndarray:
    out = np.zeros(16)
    out[order] = row
    return out


if __name__ == "__main__":
    main()
