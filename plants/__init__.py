"""Things that advance in time: the Plant protocol, Python models and the FMU adapter."""
