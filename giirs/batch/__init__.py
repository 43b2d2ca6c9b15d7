"""Run the pipeline over many sequence files: one machine or a Dask cluster, resumably.

The data flow of a batch, one module each:

- :mod:`giirs.batch.inputs`: files, folders, patterns and list files -> the files to process;
- :mod:`giirs.batch.run`: the driver: resume, chunks, retries, the report;
- :mod:`giirs.batch.engines`: where tasks run (this process, a process pool, Dask);
- :mod:`giirs.batch.work`: what a worker does with a task and with each of its files;
- :mod:`giirs.batch.names`: each input's safe, stable output name;
- :mod:`giirs.batch.table`: the results table, ``results.parquet`` and ``results.csv``.

Each file is read, processed and written by the worker that has it (``<out>/<name>.result.json``,
and ``<name>.rrd`` when a recording policy asks), so a bad file or a dead worker costs only
its own outputs, and a rerun of the same command finishes what is missing. Every output is
written under a temporary name unique to its writer and renamed into place. The table's
schema and the run's options: ``docs/batch.md``.
"""

from giirs.batch.inputs import find_sequences, read_list_file
from giirs.batch.run import BatchReport, OutputNameWarning, process_files, run_batch
from giirs.batch.table import read_results, sequence_view
from giirs.batch.work import FileOutcome, process_file, process_recorded

__all__ = [
    "BatchReport",
    "FileOutcome",
    "OutputNameWarning",
    "find_sequences",
    "process_file",
    "process_files",
    "process_recorded",
    "read_list_file",
    "read_results",
    "run_batch",
    "sequence_view",
]
