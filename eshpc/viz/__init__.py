"""Showing results: plots, meshcat animations, the figures of record, notebook helpers.
They draw what they are given and run no flight, but for ``figure_files``, which runs the
experiments behind the figures of record to write them to files."""
