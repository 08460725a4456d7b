"""Test-only code: fake job kinds, the load generator, job polling. Not part of the wheel."""
