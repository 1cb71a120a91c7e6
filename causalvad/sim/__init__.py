"""Closed-loop driving in the Causal Driving World.

  routes.py        closed-loop routes: scenes drawn from a split's SCM, 20-40 s, the expert's log
  env.py           DrivingEnv (gymnasium): plan in, world-rendered observation out
  observe.py       the observation: world.frames.build_frames on windowed simulated arrays
  controller.py    pure pursuit + speed loop on the world's kinematic bicycle (10 Hz)
  reactive.py      the world's IDM stepped against the simulated ego (reactive mode)
  profile.py       metric profiles: DrivingRules (bench2drive | legacy), PdmsRules (navsim-v1 | legacy)
  infractions.py   collisions, off-road / wrong direction, route deviation, blocking, the route clock
  roadmap.py       drivable area, lanes and junction box for the metrics
  collisions.py    ego box, contacts, nuPlan collision types
  pdms.py          NAVSIM's PDM score of one rollout (pure)
  pdms_frames.py   PDMS on a route's key frames (4 s non-reactive rollouts)
  driving_score.py Bench2Drive-style DS / RC / SR (pure)
  planners.py      one planner interface: sample -> plan (6,2); runs, baselines, expert
  vector.py        batched rollouts: routes in flight, one planner call per step (and PDMS alone)
  workers.py       routes sharded over worker processes
  drive.py         `causalvad drive` -> DRIVE.json
  rollout.py       a rollout an outside planner drove in the env, replayed and scored -> DRIVE.json
  inertia.py       the inertia test (start behind a lead that drives off; false starts its control)
  compare.py       `causalvad drive-compare`: planners on the same routes, paired route-bootstrap intervals
  video.py         rollout GIF / MP4 through matplotlib's animation writers
  highway/         the highway-env adapter (the [highway] extra)

Imports: eval/ (the planner factory, the baselines, the perturbations, the bootstrap), world/,
data/ and the base floor; the model only through eval's planners.
"""
