# The embedded demo: transfer the source's walk cycle to the target.
# Made by scripts/make_demo_models.py; paths are relative to this file.
source:
  reference: source.obj
  poses: [source-walk/walk_*.obj]
target:
  reference: target.obj
markers: markers.yml
output:
  fps: 12                 # the walk's frame rate
