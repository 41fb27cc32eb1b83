"""dldsctl: reproduce and extend deep sequenced LDS (dLDS) policies on Metaworld.

Layers, bottom to top; a module imports only from its own folder and those above it here:
errors/files/toolchain → maths → env → lfd → training → runs → figures → cli.
"""
