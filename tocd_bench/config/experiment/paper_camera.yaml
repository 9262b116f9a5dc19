# @package _global_
# The paper's camera: 256 x 900 RGB (TCP's front camera). About 9x the pixels of
# the CPU default, so expect slower rendering and codecs.
world:
  camera:
    height: 256
    width: 900
