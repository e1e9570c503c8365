"""Showing results: plots, meshcat animations, the figures of record, notebook helpers.
They draw what they are given; they run no flight."""
