"""The pythonfmu wrappers: one generic slave (:mod:`.block_slave`) for every Block.

:mod:`fmus.build` writes a copy of ``block_slave.py`` into each FMU with its model
identifier and the name of the bundled models package filled in; nothing here holds an
equation.
"""
