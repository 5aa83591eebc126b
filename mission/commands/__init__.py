"""One module per CLI command group; each exposes ``register(app)``.

Commands stay thin: parse, build a config, call one public function, print, exit. Heavy
imports (torch, sim, links) happen inside the command functions so ``--help`` stays fast.
"""
