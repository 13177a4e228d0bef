"""The reports: terminal tables, figures, the report, the sweep's and study's folders."""
