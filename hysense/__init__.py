"""hysense: coordinated robotic sensor planning as a distributed runtime.

Its packages are imported as ``hysense.runtime``, ``hysense.world``, ``hysense.agents``,
``hysense.coordinator``, ``hysense.launch``, ``hysense.bridge``, ``hysense.recorder`` and
``hysense.bench``: the folders of those names at the repository's root, linked here, so
that nothing hysense installs takes a top-level name (``launch``, ``world``, …) another
program may have."""
