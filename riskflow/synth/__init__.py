"""Synthetic, seeded, georeferenced aerial scenes with pixel-exact ground truth (tests, demo, training).

scene: rendering and writing a scene window by window; style: its classes, colours and textures; blocks: the
procedural city's street lines and blocks; streets: street furniture and the layers that reach a window;
drawing: the canvas, noise and primitives; flood: the domain shift, a flood the model never saw.
"""

import lazy_loader

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__,
    submod_attrs={
        'scene': ['SYNTH_CLASSES', 'render_window', 'write_scene'],
    },
)
