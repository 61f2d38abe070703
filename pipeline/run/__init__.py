"""Running the pipeline: stages, the store of intermediates, batches and reports.

Owns: the ``Stage`` protocol (``stage``), keys, locks and manifests (``store``), the stage
registry (``registry``, the one place that imports ``stages``), the runner, ``status``,
finished-run folders, batches and their index, the HTML reports.
May import: every library package except ``cli``.
"""
