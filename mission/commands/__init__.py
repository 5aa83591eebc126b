"""One module per CLI command group; each exposes ``register(app)``.

Commands stay thin: parse (the shared parsers are in :mod:`mission.commands.options`), build a
config, call one public function of a room (``mission.offline``, ``mission.plan``,
``mission.files``, ``mission.sitl``, ...), print, exit. Heavy imports (torch, sim, links) happen
inside the command functions so ``--help`` stays fast.
"""
