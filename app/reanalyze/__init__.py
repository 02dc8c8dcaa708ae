"""``rodforce reanalyze``: recorded runs solved again on a Dask cluster, results as Parquet.

Inputs are files (or folders of them, searched recursively for ``*.json``, ``*.jsonl``,
``*.ndjson``); each file is one *recording*, named by the file's name without its
extension:

- a sequence request (the body of ``POST /v1/estimate/sequence``, JSON);
- JSON Lines: a first line ``{"settings": {...}}`` (the first message of ``/v1/stream``)
  then one frame ``{"id"?, "t_s"?, "centerline": {...}}`` per line;
- one frame (the body of ``POST /v1/estimate``).

A recording is one Dask task, solved by the code of the route (:func:`run_sequence`, or
the ``/v1/estimate`` path for a single frame), so its rows are that reply's. A pooled,
centred-window recording longer than ``chunk_frames`` is split into chunks that run in
parallel (cut by the solver's
:func:`~rodforce.solver.methods.sequence_runner.plan_chunks`, each solved by the same
sequence runner as the route); their track ids are linked once, in frame order, on the
client.

The client reads the inputs and writes the outputs; workers need no access to either.
Under ``out``: ``forces/``, ``frames/``, ``errors/`` (hive-partitioned Parquet,
``<table>/recording=<name>/part-0.parquet``), ``_manifests/<name>.json`` (a recording is
finished when its manifest says so), and ``summary.json``. A recording's files are written
to ``out/.tmp`` and moved into place with :func:`os.replace`, its manifest last, so a rerun
skips exactly the finished recordings and redoes the rest.
"""

from rodforce.app.reanalyze.common import (
    BLAS_ENV,
    DEFAULT_CHUNK_CONTEXT,
    DEFAULT_CHUNK_FRAMES,
    METHODS,
    TABLES,
    ReanalyzeError,
)
from rodforce.app.reanalyze.inputs import Loaded, find_inputs, load_input
from rodforce.app.reanalyze.run import Summary, reanalyze
from rodforce.app.reanalyze.tables import Store, read_table, recording_rows
from rodforce.app.reanalyze.tasks import (
    Task,
    join_parts,
    make_tasks,
    run_task,
    worker_info,
)

__all__ = ["BLAS_ENV", "DEFAULT_CHUNK_CONTEXT", "DEFAULT_CHUNK_FRAMES", "METHODS", "TABLES",
           "Loaded", "ReanalyzeError", "Store", "Summary", "Task", "find_inputs", "join_parts",
           "load_input", "make_tasks", "read_table", "reanalyze",
           "recording_rows", "run_task", "worker_info"]
