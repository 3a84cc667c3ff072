"""Step 2 of the method: risk-aware cost maps and exact least-cost candidate paths, and their MC samples.

cost: C(label) + λ·Var and the other cost modes, obstacle inflation, coarse grids, impassable cells as stored (NaN) and read (+inf); paths: the candidate-path
record and skimage's MCP search (the reference), point snapping; least_cost: the exact search (Dijkstra with
a bucket queue) over cost tiles read on demand, its numba kernels in least_cost_kernels, with search_bounds (its provable lower and upper bounds) and
search_tiles (its resident tiles); candidates: one (demand, λ)'s candidate paths from the cost COG; blocking:
when one MC sample blocks a route; detour: local re-routing of a blocked route; path_samples: each MC
sample's cost along each path, as one sparse product; fallback: the map and the marks of fallback routes, which
may cross predicted-impassable ground at a probability-weighted price where no λ's map connects a pair; novel_ground:
novel ground (novelty above its threshold) priced as uncertain, in the cost and in the samples.
"""

import lazy_loader

MEMORY_MB = 384  # a search's tile pool (least_cost): room for the front of a 16384² search (benchmarks/README.md, scale)

__getattr__, _, __all__ = lazy_loader.attach(
    __name__,
    submod_attrs={
        'blocking': [
            'BlockingRule', 'DETOURS', 'blocked_at', 'footprint_area', 'footprint_cost', 'footprint_obstacles', 'obstacles',
            'probability_obstacles', 'sample_levels', 'window_margin'
        ],
        'candidates': ['search_candidates'],
        'cost': [
            'coarse_to_fine_path', 'coarsen', 'cost_block', 'cost_floor', 'expected_cost', 'impassable_probability',
            'inflate_obstacles', 'mode_cost', 'polyline', 'read_cost', 'risk_cost', 'sample_frequencies', 'stored_cost'
        ],
        'detour': ['detour', 'detour_costs', 'route_window', 'sample_field'],
        'fallback': ['crossing', 'crossing_cost', 'metres_on'],
        'least_cost': [
            'TILE', 'array_reader', 'coarse_paths', 'least_cost_paths',
            'search_demand_cog', 'search_demand_exact'
        ],
        'least_cost_kernels': ['HS', 'cost_to_go_bound', 'nearest_candidates'],
        'novel_ground': ['novel_samples', 'novelty_cost', 'novelty_excess'],
        'path_samples': ['efficiency', 'independent_sample_costs', 'p_blocked', 'path_weights', 'sample_costs'],
        'paths': [
            'PathResult', 'corridor_window', 'merge_candidates', 'search_demand', 'search_demand_windowed',
            'search_demands', 'snap_in_raster', 'snap_to_passable'
        ],
        'search_bounds': [
            'RING_BLOCKS', 'block_min', 'block_pass', 'cells_of', 'ring_block', 'start_bounds', 'upper_bounds'
        ],
    },
)
__all__.append("MEMORY_MB")  # defined here, not in a submodule: the job's defaults need it without numba


def __dir__() -> list[str]:
    return list(__all__)
