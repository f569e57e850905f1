"""furrow.metrics: the low-level metric functions every layer above may use.

Pure numpy/scipy/pandas: trajectory alignment, APE/RPE, KITTI drift, end-point error and NEES
(:mod:`furrow.metrics.trajectory`), and classifier metrics (:mod:`furrow.metrics.classifier`).
They import nothing of furrow above :mod:`furrow.io` (DESIGN.md, "Layers").
"""
