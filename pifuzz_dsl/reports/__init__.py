"""Reports on campaign folders (table, Figure 3, report.md/html) and bug replays."""
