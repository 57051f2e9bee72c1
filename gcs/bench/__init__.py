"""Benchmarks behind ``gcs bench …``: one module per subject, each a function that measures and
returns a plain result (dict or dataclass) that the CLI prints as text, JSON or Markdown.  The
Typer commands in ``gcs.cli.bench*`` only parse options and print."""
