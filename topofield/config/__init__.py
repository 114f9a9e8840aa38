"""How a build is configured, in one place.

- :mod:`topofield.config.build`: :class:`~topofield.config.build.BuildConfig`, the whole typed
  tree of a build (targets, field, training, index, query, map, validator, layout), its named
  presets (``PRESETS``) and its manifest record (``to_record`` / ``from_record``).
- :mod:`topofield.config.records`: every config dataclass to and from its JSON form.

Nothing is imported here: the part configs import :mod:`~topofield.config.records`, and
:mod:`~topofield.config.build` imports the part configs.
"""
