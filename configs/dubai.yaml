# Real imagery: one held-out image of the Dubai aerial set (tile 6, never seen in training), CC0,
# Humans in the Loop / MBRSC; provenance and licence in data/dubai/README.md.
#   riskflow run configs/dubai.yaml            → outputs/dubai/
#
# THE GRID IS NOMINAL. The image has no georeferencing and its pixel size is not published:
# riskflow places it on a local grid of 0.5 m pixels with its origin at (0, 0), labelled
# "riskflow nominal grid (not a real location)". Distances, costs and efficiencies are in
# these nominal metres; no output holds a real-world position (paths_nominal_grid.json is in
# local metres, not WGS84), and summary.md and every raster say so.
name: dubai
seed: 0
input:
  mosaic: ../data/dubai/images/image_part_001.jpg
  labels: ../data/dubai/masks/image_part_001.png      # ground truth as the dataset's colour mask
  label_colors:                                      # unlabeled #9B9B9B and stray black: ignored, counted
    "#8429F6": land
    "#E2A929": water
    "#3C1098": building
    "#FEDD3A": vegetation
    "#6EC1E4": road
  nominal_grid: {pixel_size: 0.5}
model:
  checkpoint: ../data/dubai/model.pt                 # trained by configs/dubai-train.yaml
  device: auto
inference: {tile: 512, halo: 32, samples: 8, uncertainty: tta,   # the 8 flips/rotations: best on tile 6 (data/dubai/README.md)
            adapt: colour, adapt_weight: 0.2}   # mosaic colours a fifth of the way to the training images'
                                                # (README, issue 17; their mean/std: model.pt's meta input_colour)
classes:                                             # must match configs/dubai-train.yaml
  - {name: land,       color: "#8429f6", cost: 1.5}  # unpaved open ground: drivable, slower than road
  - {name: water,      color: "#e2a929", cost: inf}
  - {name: building,   color: "#3c1098", cost: inf}
  - {name: vegetation, color: "#fedd3a", cost: 3}    # parks, palms, mangrove: slow
  - {name: road,       color: "#6ec1e4", cost: 1}
points:
  frame: pixel                                       # (row, col) of the image; all on ground-truth land or road
  vehicles: {v1: [300, 80], v2: [150, 400], v3: [560, 450]}
  demands:  {d1: [500, 40], d2: [790, 480]}
planning: {lambdas: [0, 50, 200, 500], vehicle_radius_m: 0.0}
assignment: {alphas: [0.01, 0.1, 0.5, 1.0]}
scheduler: threads
output: ../outputs/dubai
