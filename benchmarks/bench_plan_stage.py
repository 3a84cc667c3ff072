"""A finished run's plan-stage searches again, at several planning.search_memory_mb: time, peak RSS, tiles.

Reads the run folder of JOB (its cost COGs and plan/candidates.json's snapped points) and runs the
stage's M·K exact searches (riskflow.planning.least_cost.search_demand_cog) on dask's threads scheduler
(2 threads, as the stage), once per memory setting, each in a child process so that its peak RSS
(ru_maxrss) is its own. Asserts that every setting gives the same costs.

    python benchmarks/bench_plan_stage.py outputs/bench/spread_16384.yaml --memory-mb 1024 384
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def searches(job_path: str, memory_mb: float) -> None:
    """The child: every (λ, demand) search of the run, one line of stats each, then the totals as JSON."""
    import dask
    import rasterio

    from riskflow.classes import class_costs
    from riskflow.planning import cost_floor, search_demand_cog
    from workflow.job import load_job
    from workflow.run import cost_map_name

    job = load_job(Path(job_path))
    run = Path(job.output)
    points = json.loads((run / "plan" / "candidates.json").read_text())["points"]
    starts = {k: tuple(v) for k, v in points["vehicles"].items()}
    min_cost = cost_floor(class_costs(job.class_specs))
    items = [(str(run / cost_map_name(lam)), lam, d, tuple(rc)) for lam in job.planning.lambdas
             for d, rc in points["demands"].items()]
    with rasterio.open(items[0][0]) as ds:
        shape = ds.shape

    def one(item):
        stats, t0 = {}, time.thread_time()
        res = search_demand_cog(item[0], shape, item[3], starts, min_cost, memory_mb, stats=stats)
        stats["cpu_s"] = round(time.thread_time() - t0, 1)
        return stats, {k: None if r is None else r.cost for k, r in res.items()}

    t0, c0 = time.perf_counter(), time.process_time()
    out = dask.compute(*[dask.delayed(one)(it) for it in items], scheduler="threads", num_workers=2)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    cells = shape[0] * shape[1]
    for (_, lam, d, _), (st, _) in zip(items, out):
        print(f"  λ={lam:g} {d}: settled {st['settled'] / cells:.0%}, tiles read {st['tiles_read']}, resident ≤ "
              f"{st['tiles_resident_max']}, front ≤ {st['tiles_open_max']}, evicted {st['tiles_evicted']}, "
              f"{st['cpu_s']} CPU s", file=sys.stderr)
    print(json.dumps({"wall_s": wall, "cpu_s": cpu, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "searches": len(items), "costs": [c for _, c in out]}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("job")
    ap.add_argument("--memory-mb", type=float, nargs="+", default=[1024.0, 384.0])
    ap.add_argument("--child", type=float, help=argparse.SUPPRESS)
    a = ap.parse_args()
    os.environ.setdefault("GDAL_CACHEMAX", "128")  # what `riskflow` sets (workflow/cli.py)
    if a.child is not None:
        return searches(a.job, a.child)
    first = None
    for mem in a.memory_mb:
        r = json.loads(subprocess.run([sys.executable, __file__, a.job, "--child", str(mem)], check=True,
                                      stdout=subprocess.PIPE, text=True, cwd=ROOT).stdout)
        first = first or r["costs"]
        assert r["costs"] == first, f"search_memory_mb {mem:g} changed a cost"
        print(f"search_memory_mb {mem:g}: {r['searches']} searches, wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s, "
              f"peak RSS {r['peak_rss_mb']:.0f} MB; costs identical to the first setting's", flush=True)


if __name__ == "__main__":
    main()
