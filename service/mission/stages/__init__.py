"""The mission's stages (room scans, search, excursion stops, graph building), as parts of `MissionState`."""
