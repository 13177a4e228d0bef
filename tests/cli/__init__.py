"""The command line as users run it: commands, exit codes, outputs, packaging, the import contract."""
