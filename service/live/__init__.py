"""Watching a run: the terminal progress display, the live Foxglove server, the room map as a
`foxglove.Grid`, the shipped Foxglove layout and the report rebuilt from any run log."""
