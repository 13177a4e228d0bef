"""Data shipped with pcavoid: the BARN worlds (``barn_worlds.json``, see ``BARN-LICENSE.md``)."""
