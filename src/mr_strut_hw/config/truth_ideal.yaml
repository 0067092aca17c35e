# Sim twin truth with every effect off and an ideal sensor: reproduces `mr-strut simulate --effects cavitation`
# (the vapour-pressure floor is part of every truth the twin runs: a liquid carries no tension).
truth:
  params: identified
  effects: []
  parameters: {}
  form: mass
  max_step_s: 2.5e-5          # the model's default step (mr_strut_model.strut.MAX_STEP_S)
sensor:
  seed: 0
  channels: {}                # no channel listed: the truth passes through untouched
