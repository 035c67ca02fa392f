"""The application face: scenario files, building a run from them, the CLI, reports, viewers and
the bench."""
