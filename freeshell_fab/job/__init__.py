"""The whole job, mesh -> layout -> plate -> G-code -> printer, and its report.

- :mod:`~freeshell_fab.job.model`: ``job.json``'s typed record and the job folder's file names;
- :mod:`~freeshell_fab.job.run`: :func:`run_job`, the stages in order;
- :mod:`~freeshell_fab.job.instructions`: heating the plate, printing a file offline;
- :mod:`~freeshell_fab.job.report`: ``report.html``.

Imports run one way: run -> report -> model, run -> instructions -> model.
"""

from freeshell_fab.job.instructions import heating_instructions, offline_instructions
from freeshell_fab.job.model import JOB_FILES, JobReport
from freeshell_fab.job.run import run_job, simulated_as

__all__ = ["JOB_FILES", "JobReport", "heating_instructions", "offline_instructions", "run_job", "simulated_as"]
