"""The `dcwm` command line: a thin Typer shell over `dcwm_pipeline` (installed as `dcwm_pipeline.cli`)."""
