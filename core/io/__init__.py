"""Project files (project.json + arrays.npz), atomic writes, exporters and readers."""
