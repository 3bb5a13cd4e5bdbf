# Horse -> camel, the paper's Figure 1 (Sumner & Popovic 2004).
# Fill models/sumner/ first: python scripts/get_data.py --from ../shared/data
# Paths are relative to this file.
source:
  reference: ../models/sumner/horse-poses/horse-reference.obj
  poses:
    - ../models/sumner/horse-poses/horse-01.obj
    - ../models/sumner/horse-poses/horse-02.obj
    - ../models/sumner/horse-poses/horse-03.obj
    - ../models/sumner/horse-poses/horse-04.obj
    - ../models/sumner/horse-poses/horse-05.obj
    - ../models/sumner/horse-poses/horse-06.obj
    - ../models/sumner/horse-poses/horse-07.obj
    - ../models/sumner/horse-poses/horse-08.obj
    - ../models/sumner/horse-poses/horse-09.obj
    - ../models/sumner/horse-poses/horse-10.obj
target:
  reference: ../models/sumner/camel-poses/camel-reference.obj
markers: ../models/sumner/markers-horse-camel.yml
constraints:
  # One vertex under each hoof follows the horse's (the paper's Sec. 6 constrains a vertex on
  # each camel foot): feet that stand still in the gallop stand still on the camel.
  follow: ["7553:12719", "2763:7990", "6521:11533", "2122:8640"]
