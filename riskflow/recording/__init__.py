"""The MCAP record of a run, which Foxglove replays.

recorder: the writer every stage publishes through; readback: reading a record back (complete?, channels,
time span, stage table); recovery: a valid file from what a killed writer left; layout: the Foxglove layout
that goes with it.
"""

import lazy_loader

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__,
    submod_attrs={
        'layout': ['PANEL_TYPES', 'leaves', 'write_layout'],
        'readback': ['format_summary', 'is_complete', 'summarize'],
        'recorder': ['MCAP_MAGIC', 'Recorder', 'SKIPPED'],
        'recovery': ['recover'],
    },
)
