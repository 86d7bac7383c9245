"""What a run leaves behind: the records agents write line by line, the run folder
(``results.json``, the EPOS dataset and outputs), the results assembled from the records,
energy accounting, open data and the report. Files only: no mesh, no drones."""
