"""The application that reproduces the paper, on top of the learning library in ``agents``.

- :mod:`agents.paper.experiments`: the paper's experiments as data (runs, evaluations).
- :mod:`agents.paper.reproduce`: trains and evaluates them (``pymunk-fair reproduce``).
- :mod:`agents.paper.results_page`: the results page and the README's navigation table.
- :mod:`agents.paper.paper_results`: the paper's own tables, to compare with.
- :mod:`agents.paper.protocol_search`, :mod:`agents.paper.fen_readings`,
  :mod:`agents.paper.formation_options`: measurements the results page reports.
- :mod:`agents.paper.media`: remakes the documented images and videos.

The library never imports this package.
"""
