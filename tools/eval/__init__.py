"""`eyehand eval`: seeded trials of the paper's experiments through the real services, and the report.

plan (what to run) -> artifacts (demos and models, cached) -> runner (services, trials) -> report.
"""

from tools.eval.cli import add_arguments, run

__all__ = ["add_arguments", "run"]
