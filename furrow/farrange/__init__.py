"""Far-range terrain map (issue 16): near-range labels carried to all the ground the camera sees.

Training samples are image tiles of ground that the vehicle later felt (patches labelled by the
near-range classifier, or the training runs' labels), seen from keyframes before the vehicle got
there, at several ranges; an appearance model told the range labels the tiles covering the
visible ground out to ``map.far_range_m``; the tiles' class probabilities are fused into a
world-frame grid of ``map.cell_m`` cells (log-odds over views).
"""
