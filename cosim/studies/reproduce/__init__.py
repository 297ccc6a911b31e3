"""The reproduction study: ``claims`` recomputes each numerical claim of the paper under each reading,
``report`` writes ``docs/reproduction.md`` from those numbers.  ``cosim reproduce`` runs them."""
