# The demo job: the bundled synthetic scene (0.5 m pixels, UTM 33N) with a flood in its centre
# that the bundled model never saw in training, three vehicles west of it and two demands east.
# riskflow run configs/demo.yaml  →  outputs/demo/ (open summary.md first)
name: demo
seed: 0
input:
  mosaic: ../data/demo/image.tif
  labels: ../data/demo/labels.tif      # ground truth: adds the evaluation stage
model:
  checkpoint: ../data/demo/model.pt
  device: auto
inference: {tile: 256, halo: 32, samples: 20}
# Costs follow the paper (navigable 1, tree 2, non-navigable 3) with water impassable: the flood is
# water in the ground truth. Small objects (car, person, fence, pole) cost 10 rather than inf: one
# stochastic pass flickers a few of their pixels onto any 500 m route, and inf would block every MC
# sample of every route (measured: 100% blocked), which would leave CVaR nothing to compare.
classes:                               # order = label value; cost inf = impassable
  - {name: road,         color: "#804080", cost: 1}
  - {name: sidewalk,     color: "#f423e8", cost: 1}
  - {name: building,     color: "#c00000", cost: 3}
  - {name: tree,         color: "#00a000", cost: 2}
  - {name: grass,        color: "#a0e060", cost: 1.5}
  - {name: car,          color: "#4040c0", cost: 10}
  - {name: person,       color: "#ffd000", cost: 10}
  - {name: fence,        color: "#be9999", cost: 10}
  - {name: pole,         color: "#999999", cost: 10}
  - {name: water,        color: "#2060ff", cost: inf}
  - {name: rubble,       color: "#a05a2c", cost: 2.5}
  - {name: bare_ground,  color: "#e0c890", cost: 1.5}
points:
  frame: pixel                         # (row, col); crs and lonlat work too
  vehicles: {v1: [222, 20], v2: [626, 20], v3: [836, 20]}
  demands:  {d1: [626, 1000], d2: [222, 1000]}
  snap_radius_m: 5
planning: {lambdas: [0, 100, 400], vehicle_radius_m: 0.25}
# S = 60 passes for the path efficiencies, rerun only on the tiles the routes cross: with T = 20 alone every
# assignment has CVaR 0 at α = 0.1 (2 samples in the tail) and the choice falls to the tie-break (the α = 1 one)
sampling: {blocking: footprint, passes: 60}
assignment: {alphas: [0.01, 0.1, 1.0], delta: 0.05, gamma: auto, rounds: vehicles, solver: default}
scheduler: threads
output: ../outputs/demo
record: {mcap: true, preview_max_px: 1024, tile_previews: 64}
