"""The data layer: the replay buffer (:mod:`.replay`), segments and how queries are chosen
from them (:mod:`.segments`), and the preference store (:mod:`.store`, over
:mod:`.sqlite_file`) with the second person's answers (:mod:`.second_opinions`).

This package imports nothing itself: the store and its helpers load without JAX, so that
``gapref export`` and the labeling page stay light.
"""
