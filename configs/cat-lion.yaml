# Cat -> lion, the paper's Figure 5 (Sumner & Popovic 2004).
# The meshes are not part of deftransfer (third-party licenses): fill models/sumner/ with
#   python scripts/get_data.py --from ../shared/data      (or see get_data.py for where to get them)
# Paths are relative to this file. The lion poses are the paper's own results, for comparison:
# `deftransfer run` reports how far its results are from them.
source:
  reference: ../models/sumner/cat-poses/cat-reference.obj
  poses:
    - ../models/sumner/cat-poses/cat-01.obj
    - ../models/sumner/cat-poses/cat-02.obj
    - ../models/sumner/cat-poses/cat-03.obj
    - ../models/sumner/cat-poses/cat-04.obj
    - ../models/sumner/cat-poses/cat-05.obj
    - ../models/sumner/cat-poses/cat-06.obj
    - ../models/sumner/cat-poses/cat-07.obj
    - ../models/sumner/cat-poses/cat-08.obj
    - ../models/sumner/cat-poses/cat-09.obj
target:
  reference: ../models/sumner/lion-poses/lion-reference.obj
  poses:
    - ../models/sumner/lion-poses/lion-01.obj
    - ../models/sumner/lion-poses/lion-02.obj
    - ../models/sumner/lion-poses/lion-03.obj
    - ../models/sumner/lion-poses/lion-04.obj
    - ../models/sumner/lion-poses/lion-05.obj
    - ../models/sumner/lion-poses/lion-06.obj
    - ../models/sumner/lion-poses/lion-07.obj
    - ../models/sumner/lion-poses/lion-08.obj
    - ../models/sumner/lion-poses/lion-09.obj
markers: ../models/sumner/markers-cat-lion.yml
