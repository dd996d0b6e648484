"""A live scope in the browser for real-time and HIL runs, and for recorded ones.

- :mod:`.live`: the run's side (the tap its loop writes to, the server process);
- :mod:`.ring`: the shared-memory ring between the two (single producer, no lock);
- :mod:`.stream`: the live run as the server sees it (decimation, statistics, pages);
- :mod:`.runs`: recorded runs (CSV) for ``cosim scope``;
- :mod:`.server`: the web server (tornado) and its security;
- :mod:`.views`: what the page shows by default; ``web/``: the page (uPlot from npm).

docs/scope.md tells how to use it.
"""
