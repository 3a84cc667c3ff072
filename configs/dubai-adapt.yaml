# configs/dubai.yaml adapted to 64 scribbles (1% of the image's pixels, drawn by benchmarks/scribbles.py's
# simulated annotator, seed 0, on the grid's local metres): the adapt stage fine-tunes model.pt on them
# before infer (README, "Adapting to your mosaic"; measured: data/dubai/README.md, "Adapting to sparse labels").
#   riskflow run configs/dubai-adapt.yaml      → outputs/dubai-adapt/
name: dubai-adapt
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
  sparse_labels: ../data/dubai/scribbles_image_part_001.geojson   # class names in attribute `class`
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
output: ../outputs/dubai-adapt
