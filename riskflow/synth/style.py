"""The synthetic scene's classes and label values, and the colours, textures and sizes its objects are drawn with."""

from __future__ import annotations

import math

import numpy as np

from riskflow.classes import ClassSpec

INF = math.inf

SYNTH_CLASSES: list[ClassSpec] = [
    ClassSpec("road", (0x80, 0x40, 0x80), 1.0),
    ClassSpec("sidewalk", (0xF4, 0x23, 0xE8), 1.0),
    ClassSpec("building", (0xC0, 0x00, 0x00), 3.0),
    ClassSpec("tree", (0x00, 0xA0, 0x00), 2.0),
    ClassSpec("grass", (0xA0, 0xE0, 0x60), 1.5),
    ClassSpec("car", (0x40, 0x40, 0xC0), INF),
    ClassSpec("person", (0xFF, 0xD0, 0x00), INF),
    ClassSpec("fence", (0xBE, 0x99, 0x99), INF),
    ClassSpec("pole", (0x99, 0x99, 0x99), INF),
    ClassSpec("water", (0x20, 0x60, 0xFF), INF),
    ClassSpec("rubble", (0xA0, 0x5A, 0x2C), 2.5),
    ClassSpec("bare_ground", (0xE0, 0xC8, 0x90), 1.5),
]
(ROAD, SIDEWALK, BUILDING, TREE, GRASS, CAR, PERSON, FENCE, POLE, WATER, RUBBLE, BARE) = range(12)
FLOOD_APPEARANCE = 12  # texture row used for flood water (labelled WATER)
FLOODABLE = np.zeros(256, bool)  # labels a flood covers (buildings, trees, cars, ... stick out)
FLOODABLE[[ROAD, SIDEWALK, GRASS, RUBBLE, BARE]] = True

SPACING = 210  # nominal street spacing (px)
JITTER = 30  # street position jitter (px)
MARGIN = 64  # farthest any object's pixels or shadow reach outside its block or street (px)
SUN = (0.55, 0.835)  # unit direction shadows are cast in (x right, y down): sun in the north-west
SHADOW_PX_PER_M = 1.4  # shadow length per metre of height at 0.5 m pixels (sun elevation ~55 deg)
SHADOW_TINT = np.array([0.56, 0.53, 0.44], np.float32)  # darkening of a full shadow per channel (bluish)

# Texture amplitudes per appearance (the 12 labels, then flood): multipliers of the
# low (160 px), mid (24 px) and fine (4 px) value-noise octaves and of pixel noise.
TEX = np.array(
    [  # low   mid   fine  pixel
        [0.07, 0.04, 0.03, 0.05],  # road
        [0.05, 0.03, 0.04, 0.05],  # sidewalk
        [0.03, 0.02, 0.02, 0.03],  # building
        [0.08, 0.10, 0.24, 0.07],  # tree
        [0.12, 0.10, 0.07, 0.07],  # grass
        [0.00, 0.00, 0.02, 0.03],  # car
        [0.00, 0.00, 0.03, 0.05],  # person
        [0.04, 0.02, 0.04, 0.05],  # fence
        [0.02, 0.00, 0.03, 0.04],  # pole
        [0.05, 0.06, 0.02, 0.02],  # water
        [0.08, 0.14, 0.26, 0.16],  # rubble
        [0.10, 0.10, 0.09, 0.07],  # bare ground
        [0.06, 0.12, 0.05, 0.03],  # flood
    ],
    np.float32,
)
# Hue shift per appearance, times a 64 px value noise (dry vs lush grass, muddy vs clear water ...).
TINT = np.array(
    [[2, 2, 3], [3, 3, 1], [3, 2, 0], [8, 6, -3], [14, 8, -6], [0, 0, 0], [0, 0, 0],
     [3, 2, 0], [0, 0, 0], [-3, 4, 5], [6, 4, 0], [8, 5, 0], [10, 6, -4]],
    np.float32,
)  # fmt: skip

ASPHALT = (88, 88, 92)
CONCRETE = (176, 172, 162)
GRASS_C = (96, 134, 62)
TREE_C = (52, 88, 42)
BARE_C = (164, 140, 106)
RUBBLE_C = (132, 122, 110)
POND_C = (40, 74, 84)
POOL_C = (72, 172, 198)
PAINT = (214, 214, 204)
ROOFS_PITCHED = [(165, 82, 58), (140, 70, 50), (110, 78, 62), (78, 78, 84), (96, 104, 114), (150, 150, 146)]
ROOFS_FLAT = [(186, 182, 175), (160, 158, 152), (206, 206, 201), (120, 120, 118), (94, 95, 97), (170, 160, 140)]
CARS = [(236, 236, 236), (30, 30, 33), (170, 172, 176), (110, 112, 116), (165, 32, 30), (32, 62, 140),
         (205, 205, 210), (60, 72, 60), (205, 160, 40)]  # fmt: skip
CLOTHES = [(200, 40, 40), (40, 60, 160), (230, 230, 225), (30, 30, 30), (220, 180, 40), (60, 130, 70)]
