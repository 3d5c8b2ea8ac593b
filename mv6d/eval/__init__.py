"""Evaluation of MV6D and its baselines as in the paper's Tables I-III (``mv6d eval``).

- ``methods``: ``estimate_poses`` for ``mv6d``, ``pvn3d`` (reference view alone) and ``cosypose``
  (single-view candidates of every view fused with known camera poses).
- ``cosypose``: the candidate matching and the robust object-level refinement.
- ``runner``: scenes x methods x view counts -> the eval JSON document.
- ``report``: Markdown tables in the paper's layouts; ``plots``: accuracy-threshold curves;
  ``bop_csv``: the BOP results format.
"""
