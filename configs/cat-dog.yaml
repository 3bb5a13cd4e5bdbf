# Low-poly cat (36-frame run cycle) -> German shepherd.
# Fill models/lowpoly/ first: python scripts/get_data.py --from ../shared/data
# Paths are relative to this file.
source:
  reference: ../models/lowpoly/cat/cat_reference.obj
  # The animation frames were exported at 1/10 the scale of cat_reference.obj (the median
  # edge-length ratio of frames to reference is 10.00); without this the dog would come
  # out ten times too small. `pose_scale: auto` estimates the same factor.
  pose_scale: 10
  poses:
    - ../models/lowpoly/cat/animation/cat_000001.obj
    - ../models/lowpoly/cat/animation/cat_000002.obj
    - ../models/lowpoly/cat/animation/cat_000003.obj
    - ../models/lowpoly/cat/animation/cat_000004.obj
    - ../models/lowpoly/cat/animation/cat_000005.obj
    - ../models/lowpoly/cat/animation/cat_000006.obj
    - ../models/lowpoly/cat/animation/cat_000007.obj
    - ../models/lowpoly/cat/animation/cat_000008.obj
    - ../models/lowpoly/cat/animation/cat_000009.obj
    - ../models/lowpoly/cat/animation/cat_000010.obj
    - ../models/lowpoly/cat/animation/cat_000011.obj
    - ../models/lowpoly/cat/animation/cat_000012.obj
    - ../models/lowpoly/cat/animation/cat_000013.obj
    - ../models/lowpoly/cat/animation/cat_000014.obj
    - ../models/lowpoly/cat/animation/cat_000015.obj
    - ../models/lowpoly/cat/animation/cat_000016.obj
    - ../models/lowpoly/cat/animation/cat_000017.obj
    - ../models/lowpoly/cat/animation/cat_000018.obj
    - ../models/lowpoly/cat/animation/cat_000019.obj
    - ../models/lowpoly/cat/animation/cat_000020.obj
    - ../models/lowpoly/cat/animation/cat_000021.obj
    - ../models/lowpoly/cat/animation/cat_000022.obj
    - ../models/lowpoly/cat/animation/cat_000023.obj
    - ../models/lowpoly/cat/animation/cat_000024.obj
    - ../models/lowpoly/cat/animation/cat_000025.obj
    - ../models/lowpoly/cat/animation/cat_000026.obj
    - ../models/lowpoly/cat/animation/cat_000027.obj
    - ../models/lowpoly/cat/animation/cat_000028.obj
    - ../models/lowpoly/cat/animation/cat_000029.obj
    - ../models/lowpoly/cat/animation/cat_000030.obj
    - ../models/lowpoly/cat/animation/cat_000031.obj
    - ../models/lowpoly/cat/animation/cat_000032.obj
    - ../models/lowpoly/cat/animation/cat_000033.obj
    - ../models/lowpoly/cat/animation/cat_000034.obj
    - ../models/lowpoly/cat/animation/cat_000035.obj
    - ../models/lowpoly/cat/animation/cat_000036.obj
target:
  reference: ../models/lowpoly/dog/dog_reference.obj
markers: ../models/lowpoly/markers-cat-dog.yml
