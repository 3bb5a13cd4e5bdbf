# The embedded demo: transfer the source's walk cycle to the target.
# Made by scripts/make_demo_models.py; paths are relative to this file.
source:
  reference: ../models/demo/source.obj
  poses:
    - ../models/demo/source-walk/walk_00.obj
    - ../models/demo/source-walk/walk_01.obj
    - ../models/demo/source-walk/walk_02.obj
    - ../models/demo/source-walk/walk_03.obj
    - ../models/demo/source-walk/walk_04.obj
    - ../models/demo/source-walk/walk_05.obj
    - ../models/demo/source-walk/walk_06.obj
    - ../models/demo/source-walk/walk_07.obj
    - ../models/demo/source-walk/walk_08.obj
    - ../models/demo/source-walk/walk_09.obj
    - ../models/demo/source-walk/walk_10.obj
    - ../models/demo/source-walk/walk_11.obj
    - ../models/demo/source-walk/walk_12.obj
    - ../models/demo/source-walk/walk_13.obj
    - ../models/demo/source-walk/walk_14.obj
    - ../models/demo/source-walk/walk_15.obj
target:
  reference: ../models/demo/target.obj
markers: ../models/demo/markers.yml
