# Trains the bundled demo model (data/demo/model.pt) on synthetic scenes without any flood.
# Make the scenes first (see data/README.md):
#   for s in 11 12 13 14 15 16; do riskflow synth --size 1024 --seed $s --out outputs/train/scene$s; done
#   riskflow train configs/train-demo.yaml --out data/demo
name: train-demo
seed: 0
classes:
  - {name: road,         color: "#804080", cost: 1}
  - {name: sidewalk,     color: "#f423e8", cost: 1}
  - {name: building,     color: "#c00000", cost: inf}
  - {name: tree,         color: "#00a000", cost: 2}
  - {name: grass,        color: "#a0e060", cost: 1.5}
  - {name: car,          color: "#4040c0", cost: inf}
  - {name: person,       color: "#ffd000", cost: inf}
  - {name: fence,        color: "#be9999", cost: inf}
  - {name: pole,         color: "#999999", cost: inf}
  - {name: water,        color: "#2060ff", cost: inf}
  - {name: rubble,       color: "#a05a2c", cost: 2.5}
  - {name: bare_ground,  color: "#e0c890", cost: 1.5}
train:
  data:
    - {image: ../outputs/train/scene11/image.tif, labels: ../outputs/train/scene11/labels.tif}
    - {image: ../outputs/train/scene12/image.tif, labels: ../outputs/train/scene12/labels.tif}
    - {image: ../outputs/train/scene13/image.tif, labels: ../outputs/train/scene13/labels.tif}
    - {image: ../outputs/train/scene14/image.tif, labels: ../outputs/train/scene14/labels.tif}
    - {image: ../outputs/train/scene15/image.tif, labels: ../outputs/train/scene15/labels.tif}
  validation:
    - {image: ../outputs/train/scene16/image.tif, labels: ../outputs/train/scene16/labels.tif}
  arch: {width: 32, depth: 4, dropout: 0.5}
  epochs: 40
  batch_size: 8
  window: 128
  windows_per_epoch: 400
  lr: 0.01
  # novelty on enc3's features (stride 4), chosen on a second flood scene (riskflow synth --seed 2 --shift): the
  # classifier's input cannot see the flood, which the network has collapsed onto building by then (data/README.md)
  novelty: {layer: enc3}
