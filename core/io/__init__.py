"""Reading and writing only: project files (project.json + arrays.npz), atomic writes, exporters, readers."""
