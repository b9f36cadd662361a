"""Campaigns: Monte Carlo / grid studies of the flight stack on Dask (``foldquad campaign``).

``spec`` reads and validates the campaign file and expands it into runs; ``task`` flies one
run (in process or over MAVLink) and turns it into a results row; ``mismatch`` builds the
true airframe of a model-mismatch run; ``executor`` runs the tasks on a Dask cluster;
``results`` reads and writes ``results.parquet``; ``report`` draws ``report.html``;
``cli`` is the command. See docs/campaigns.md.
"""
