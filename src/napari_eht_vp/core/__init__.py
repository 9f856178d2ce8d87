"""Napari-free science core of napari-eht-vp.

Pipeline, module by module:

``video`` (read recordings) → ``synthetic`` (ground-truth videos) → ``flow`` (optical flow)
→ ``roi`` / ``particles`` (virtual-particle grid) → ``tracking`` → ``tracks`` (track data,
CSV I/O) → ``pillars`` (deflection, force) → ``beats`` (twitch metrics) → ``model``
(mechanical network) → ``fit`` (closed loop: fit, residual, effect diagnosis, report).
``session`` holds every input of a run in one JSON file.
"""
