"""``furrow export mcap OUT_DIR``: results.mcap for an existing ``furrow run`` output."""

from __future__ import annotations

from pathlib import Path

from furrow.mapping.mcap import McapFiles, write_results_mcap

__all__ = ["export_mcap"]


def export_mcap(out_dir: str | Path, *, with_source: bool = False) -> McapFiles:
    """Write ``OUT_DIR/results.mcap`` and ``foxglove_layout.json`` from the output's files
    (furrow.mapping.mcap); ``with_source`` copies the source log's left images in.

    Raises:
        ReaderError: ``out_dir`` is not a run output, or ``with_source`` and its log is gone.
        WriterError: the file cannot be written.
    """
    return write_results_mcap(out_dir, with_source=with_source)
