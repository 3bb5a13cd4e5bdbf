# Facial blendshapes carried to another face: the ICT FaceKit's 12 expressions (MIT) onto
# another identity of the model, re-meshed, 1.7x larger, turned and moved, for which the
# truth is known (scripts/face_case.py builds it). Fill models/ first:
#   python scripts/get_data.py --from ../shared/data
# Paths are relative to this file.
source:
  reference: ../models/ict-face/generic_neutral_mesh.obj
  poses:
    - ../models/ict-face/browDown_L.obj
    - ../models/ict-face/browOuterUp_L.obj
    - ../models/ict-face/cheekSquint_R.obj
    - ../models/ict-face/eyeBlink_R.obj
    - ../models/ict-face/eyeWide_L.obj
    - ../models/ict-face/jawForward.obj
    - ../models/ict-face/jawRight.obj
    - ../models/ict-face/mouthClose.obj
    - ../models/ict-face/mouthFrown_L.obj
    - ../models/ict-face/mouthLeft.obj
    - ../models/ict-face/mouthRollLower.obj
    - ../models/ict-face/mouthSmile_R.obj
target:
  reference: ../models/face-target/target.obj
markers: ../models/face-target/markers.yml
constraints:
  # What an expression leaves still stays exactly still (the back of the head, the neck).
  still: true
output:
  # One glb with a morph target per expression (named after it) and a slider page.
  formats: [glb, obj]
  shapes: true
