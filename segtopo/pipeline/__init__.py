"""Batch runs: a scene file -> the stages the scene needs -> cached, resumable outputs.

A *scene* (TOML, documented in ``pipelines/README.md``) names the inputs of a batch
(globs of image stacks, folders of frames, label images, Tissue Analyzer folders) and the
parameters of each stage. The parameters of a stage are the keyword arguments of the
stage function itself (``[segment]`` = :func:`segtopo.segment.segment`, ``[topology]`` =
:func:`segtopo.topology.cell_table`, ``[cedh]`` = :func:`segtopo.stats.cedh`, ...): one
frozen dataclass per stage is built from the function's signature (:func:`stage_params`),
so a TOML key is a keyword argument, and an unknown key is an error that lists the valid
ones.

Stages of one stack (each writes into ``OUTDIR/<stack>/``):

========== ===================================== ==========================================
stage      runs when                             writes
========== ===================================== ==========================================
segment    the input is a raw membrane image     ``labels.tif``
labels     the input is already labelled         ``labels.tif`` (a copy, one page a frame)
topology   always                                ``cells.csv``
cedh       always                                ``cedh.csv``
track      >= 2 frames (and segtopo.track)       the files of ``segtopo track``
sigma      >= 2 frames                           ``sigma.csv``, ``sigma_fit.json``
a_n        >= 2 frames                           ``a_n.csv``
figures    always (and segtopo.figures)          ``overlay.png``, ``cedh.png``, ...
========== ===================================== ==========================================

Then, once for the batch, in ``OUTDIR/summary/``: pooled tables (``pool``), model
steady states and their comparison with the pooled CEDH (``models``, only with a
``[models]`` section), vertex simulations (``simulate``, only with a ``[simulate]``
section), pooled figures; then ``OUTDIR/manifest.json`` and ``OUTDIR/report.html``.

Caching. Every stage of every stack has a content key: the SHA-256 of the stage name, its
resolved parameters, the segtopo version and a hash of its source code
(:func:`~segtopo.pipeline.cache.code_version`), the keys of the stages it reads from and, for
the first stage, the bytes of the input files. A finished stage writes its outputs
atomically (``segtopo._atomic``) and then a record ``.cache/<stage>.json`` with its key and
the SHA-256 of each output. A re-run skips a stage whose record matches its key and whose
outputs are intact, so a changed parameter redoes only that stage and the ones after it,
and a killed run loses only the work in progress (the temporary files it leaves are
removed by the next run).

Parallelism. Stacks are independent jobs: local processes by default
(:class:`concurrent.futures.ProcessPoolExecutor`, one worker per available core), or a
dask.distributed scheduler (``scheduler="tcp://host:8786"``; the workers must see the same
file system). Results do not depend on the scheduler or the number of workers: every
stack is computed by the same code in one process, pooled tables are assembled in the
main process from the files in sorted stack order, and no table holds a timestamp.
Stacks are streamed frame by frame: a worker holds a few frames at a time. A batch with
fewer stacks than local workers (one long movie), or one stack on a dask cluster, spreads
the frames of each stack over the workers instead (:mod:`segtopo.pipeline.frames`), with
the same bytes.

Modules (one per part of a run):

- :mod:`segtopo.pipeline.stages`: the stage registry and each stage's parameters;
- :mod:`segtopo.pipeline.scene`: reading and checking scene files;
- :mod:`segtopo.pipeline.plan`: the stacks of a scene and the stages each needs;
- :mod:`segtopo.pipeline.cache`: content keys and cache records;
- :mod:`segtopo.pipeline.runners`: running one stack's stages in order (the registry of
  stage runners, their cache keys, streaming between stages; in worker processes);
- :mod:`segtopo.pipeline.stack_files`: a stack's raw frames and input labels read, its labels
  output written and read;
- :mod:`segtopo.pipeline.stage_segment`, :mod:`segtopo.pipeline.stage_tables`,
  :mod:`segtopo.pipeline.stage_figures`: the stage runners (segment / labels; topology,
  cedh, track, sigma, a_n; figures);
- :mod:`segtopo.pipeline.frames`: frame-parallel work on one stack (windows, ordered results);
- :mod:`segtopo.pipeline.summary`: batch-level stages (pooled tables, models, simulations);
- :mod:`segtopo.pipeline.batch`: executing a batch (workers, lock, progress, ``run_batch``).
"""

from segtopo.pipeline.batch import BatchResult, available_workers, run_batch, start_workers
from segtopo.pipeline.plan import Plan, Stack, describe_plan, plan_batch
from segtopo.pipeline.scene import INPUT_KINDS, InputSpec, Scene, implicit_scene, load_scene
from segtopo.pipeline.stages import STAGES, StageInfo, stage_available, stage_params

__all__ = [
    "STAGES",
    "INPUT_KINDS",
    "StageInfo",
    "InputSpec",
    "Scene",
    "Stack",
    "Plan",
    "BatchResult",
    "stage_params",
    "stage_available",
    "load_scene",
    "implicit_scene",
    "plan_batch",
    "describe_plan",
    "run_batch",
    "available_workers",
    "start_workers",
]
