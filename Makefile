# Every target runs the idempotent setup first, so each works from a fresh clone.
SHELL := /bin/bash
ENV := source scripts/env.sh &&
SEEDS ?= 0 1 2

.PHONY: setup lock test walk walk-free bench-video eval-walk eval-mc fusion-study tolerance sensitivity bench-graph lint gaits eval-control bench-control eval-blind bench-sim dataset dataset-looks dataset-held-out blender dataset-blender dataset-blender-train dataset-blender-train2 dataset-blender-train3 dataset-blender-train4 dataset-blender-train5 dataset-more dataset-more2 bench-blender dataset-sod4-test dataset-sod4 dataset-walk dataset-walk2 dataset-walk3 dataset-walk-wide dataset-walk-snow dataset-walk-back train train-seeing share-study calibrate-decline validate-mix ship-check eval-cnn eval-contrast pose-study eval-near-test eval-tail eval-second-look bench-cnn bench-train hparam-study

setup:
	@bash scripts/setup.sh

# The lock: every package of the venv with its exact version and sha256 hashes, resolved from
# requirements/requirements.in for Linux x86_64 / CPython 3.11 (PyPI, and /opt/wheels where this
# machine keeps the CPU build of torch). setup.sh installs it with --require-hashes.
lock: setup
	@$(ENV) uv pip compile requirements/requirements.in --generate-hashes --python-version 3.11 \
	  --python-platform x86_64-manylinux_2_28 --find-links /opt/wheels --no-emit-find-links \
	  --custom-compile-command "make lock" -o requirements/requirements.txt

test: setup
	@$(ENV) python -m pytest -q tests

lint: setup
	@$(ENV) ruff check src tests bench

walk: setup
	@$(ENV) python -m atrias_bringup.walk --steps $${STEPS:-100} --seed $${SEED:-0}

eval-walk: setup
	@$(ENV) python -m atrias_bringup.walk --steps $${STEPS:-100} --seeds $(SEEDS)

# Vision in the loop without ROS, seeds in parallel (Ray; ADDRESS=ray://... for a cluster);
# ARGS="--fusion map ..." passes options on (python -m atrias_bringup.monte_carlo --help).
# Default seeds 100-109, chosen before any figure was seen (seeds 0-2 are the graph's examples).
MC_SEEDS := $(if $(filter command line environment,$(origin SEEDS)),$(SEEDS),100 101 102 103 104 105 106 107 108 109)
eval-mc: setup
	@$(ENV) python -m atrias_bringup.monte_carlo --seeds $(MC_SEEDS) --steps $${STEPS:-1000} --low $${LOW:-0.45} \
	  --high $${HIGH:-0.85} --workers $${WORKERS:-2} $${ADDRESS:+--address $$ADDRESS} $${ARGS}

# Fusion rules replayed on the same recorded looks (truth-controlled walks of the tuning seeds)
fusion-study: setup
	@$(ENV) python -m atrias_bringup.fusion_study --seeds $${SEEDS:-400 401 402 403 404} --steps $${STEPS:-300} \
	  --low $${LOW:-0.30} --high $${HIGH:-0.90} --workers $${WORKERS:-2} $${ARGS}

# The controller's tolerance of step-length error: truth + Gaussian error, falls per 1,000 steps per sigma
tolerance: setup
	@$(ENV) python -m atrias_bringup.tolerance --workers $${WORKERS:-2} $(ARGS)

# The paper's sensitivity study: error vs step length (0.20-0.90 m) and vs camera shift, walking on truth
sensitivity: setup
	@$(ENV) python -m atrias_bringup.sensitivity --workers $${WORKERS:-2}

bench-graph: setup
	@$(ENV) python bench/bench_graph.py

# Free-running, as on the robot: the simulator paces itself at real time and the graph keeps up.
# No video by default: its render thread shares the simulator's GIL (tick p99 3.1 -> 5.3 ms); VIDEO=1 for one
walk-free: setup
	@$(ENV) python -m atrias_bringup.walk --steps $${STEPS:-100} --seed $${SEED:-7} --mode perception --free-run \
	  $(if $(VIDEO),,--no-video)

# What the walk's video costs a 100-step vision walk (with and without, interleaved)
bench-video: setup
	@$(ENV) python bench/bench_video.py --steps $${STEPS:-100}

# --- robot model, gait library, controller (issue: control) -------------------------------
gaits: setup
	@$(ENV) python -m atrias_control.gaits.library build --grid $${GRID:-0.2,0.9}

eval-control: setup
	@$(ENV) python -m atrias_control.evaluate --steps 100

bench-control: setup
	@$(ENV) python bench/bench_controller.py

# --- MuJoCo simulator (issue: simulator) -----------------------------------------------------
eval-blind: setup
	@$(ENV) python -m atrias_sim.blind_walk --steps 100 --seeds $(SEEDS) --video runs/blind/walk.mp4

bench-sim: setup
	@$(ENV) python bench/bench_sim.py

# --- dataset and CNN (issue: perception) -----------------------------------------------------
TUNE := GLIBC_TUNABLES=glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=68719476736
dataset: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod --workers 2

# The same scenes under random looks (shadows, light, texture scale, exposure...): a test set of
# renderer robustness, and training data for it
dataset-looks: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_looks --preset sod-5-looks --workers 2

# 2,000 test images whose textures were never trained on (the held-out pool of textures.json)
dataset-held-out: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_held_out --preset sod-6-held-out --test-only --total 2000 --seed 2021 --workers 2

# The paper's renderer: Blender Cycles (Debian's `blender`: `make blender` installs it). The test
# split (1,000 scenes of sod-6's distribution, never trained on) and the training slice; each
# folder also holds the MuJoCo render of the same scenes (mujoco/)
blender:
	@command -v blender >/dev/null || { echo "installing Debian's blender (apt-get install blender)"; \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends blender; }
	@blender -b --version | head -1

dataset-blender: setup
	@$(ENV) python -m atrias_perception.blender_dataset --out data/sod_blender_test --total 1000 --seed 2019 --workers 2

dataset-blender-train: setup
	@$(ENV) python -m atrias_perception.blender_dataset --out data/sod_blender_train --total 2000 --seed 2020 --samples 8 --workers 2

# 4,000 more Blender training pictures (another seed): coord_mix5's slice, with the first
dataset-blender-train2: setup
	@$(ENV) python -m atrias_perception.blender_dataset --out data/sod_blender_train2 --total 4000 --seed 2022 --samples 8 --workers 2

# 4,000 more again (a third seed), for the renderer-robust network's next fine-tune: session 28
# rendered it; `make train PRESET=coord_pitch_more3` trains beside it
dataset-blender-train3: setup
	@$(ENV) python -m atrias_perception.blender_dataset --out data/sod_blender_train3 --total 4000 --seed 2023 --samples 8 --workers 2

# and a fourth (session 29), for `make train PRESET=coord_pitch_more4`
dataset-blender-train4: setup
	@$(ENV) python -m atrias_perception.blender_dataset --out data/sod_blender_train4 --total 4000 --seed 2032 --samples 8 --workers 2

# and a fifth (session 29), for `make train PRESET=coord_pitch_more5`
dataset-blender-train5: setup
	@$(ENV) python -m atrias_perception.blender_dataset --out data/sod_blender_train5 --total 4000 --seed 2033 --samples 8 --workers 2

# 100,000 more scenes of sod-6's distribution (another seed; its train and val splits join
# coord_pitch_more's training, its test split stays unseen): ~9 min on 2 cores, 10 GB
dataset-more: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_more --preset sod-6 --total 100000 --seed 2030 --workers 2

# and 100,000 more of a third seed (coord_pitch_more2's): ~9 min on 2 cores, 10 GB
dataset-more2: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_more2 --preset sod-6 --total 100000 --seed 2031 --workers 2

bench-blender: setup
	@$(ENV) python bench/bench_blender.py

# 6,000 test images of sod-4's distribution (camera offsets to 0.20 m, no cut stones): old and new
# estimators on the same images
dataset-sod4-test: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod4_test --preset sod-4 --test-only --total 6000 --seed 2018 --workers 2

# 40,000 scenes of sod-4's distribution (the paper-like one: camera offsets to 0.20 m, no cut stones,
# MuJoCo's neutral look): what the paper's network at full size trains on (`make train PRESET=paper_sod4`)
dataset-sod4: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod4 --preset sod-4 --total 40000 --seed 2017 --workers 2

# Fresh scenes of the walks' distribution for the walking estimator (`make train PRESET=coord_walk`)
dataset-walk: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_walk --preset sod-4-walk --total 60000 --seed 2023 --workers 2

# A second draw of the same distribution (another seed): more pictures for the walking network,
# and a test split of 9,000 it never saw (`make train PRESET=coord_walk_more`)
dataset-walk2: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_walk2 --preset sod-4-walk --total 60000 --seed 2027 --workers 2

# A third draw (session 18): new pictures for the next round of the walking network (`make train PRESET=coord_walk_more3`)
dataset-walk3: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_walk3 --preset sod-4-walk --total 60000 --seed 2029 --workers 2

# The same with the camera offsets of 0.30-0.90 m walks and every scene kept, labelled with its
# first wholly visible stone (`make train PRESET=coord_walk_wide`)
dataset-walk-wide: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_walk_wide --preset sod-4-walk-wide --total 40000 --seed 2024 --workers 2

# sod-4-walk on the snow background alone (the walking network's worst background): a training
# slice of coord_walk_snow (`make train PRESET=coord_walk_snow`)
dataset-walk-snow: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_walk_snow --preset sod-4-walk-snow --total 10000 --seed 2025 --workers 2

# sod-4-walk with the camera offsets of the built mount and of one 0.10 m further back: the mount
# study's fine-tuning set (`make train PRESET=coord_walk_back`, `PRESET=second_look_walk_back`)
dataset-walk-back: setup
	@$(ENV) python -m atrias_perception.dataset --out data/sod_walk_back --preset sod-4-walk-back --total 40000 --seed 2026 --workers 2

# PRESET=coord (the shipped estimator; first runs, or resumes, its earlier cycles coord_stage1-3),
# paper_112x75 (the shipped baseline) or paper (full size, the paper's settings; ~4-6 min an epoch
# under bf16 autocast where the CPU has it, ~40 min in float32 on 2 cores);
# resumes from data/train/<PRESET>
PRESET ?= coord
WEIGHTS_coord := coord_cnn_112x75
WEIGHTS_paper_112x75 := paper_cnn_112x75
WEIGHTS_paper := paper_cnn_223x149
WEIGHTS_paper_sod4 := paper_sod4_cnn_223x149
WEIGHTS_coord_seeing := coord_seeing_cnn_112x75
WEIGHTS_second_look := second_look_cnn_112x75
WEIGHTS_coord_wide := coord_wide_cnn_112x75
WEIGHTS_coord_pose := coord_pose_cnn_112x75
WEIGHTS_coord_mix := coord_mix_cnn_112x75
WEIGHTS_coord_looks := coord_looks_cnn_112x75
WEIGHTS_coord_looks_pose := coord_looks_pose_cnn_112x75
WEIGHTS_coord_mix2 := coord_mix2_cnn_112x75
WEIGHTS_coord_mix3 := coord_mix3_cnn_112x75
WEIGHTS_coord_mix4 := coord_mix4_cnn_112x75
WEIGHTS_coord_mix5 := coord_mix5_cnn_112x75
WEIGHTS_coord_pitch := coord_pitch_cnn_112x75
WEIGHTS_coord_pitch2 := coord_pitch2_cnn_112x75
WEIGHTS_coord_pitch_mix := coord_pitch_mix_cnn_112x75
WEIGHTS_coord_pitch_hard := coord_pitch_hard_cnn_112x75
WEIGHTS_coord_pitch_more := coord_pitch_more_cnn_112x75
WEIGHTS_coord_pitch_more2 := coord_pitch_more2_cnn_112x75
WEIGHTS_coord_pitch_more3 := coord_pitch_more3_cnn_112x75
WEIGHTS_coord_pitch_more4 := coord_pitch_more4_cnn_112x75
WEIGHTS_coord_pitch_more5 := coord_pitch_more5_cnn_112x75
WEIGHTS_coord_pitch_more6 := coord_pitch_more6_cnn_112x75
WEIGHTS_coord_pitch_more7 := coord_pitch_more7_cnn_112x75
WEIGHTS_coord_pitch_more8 := coord_pitch_more8_cnn_112x75
WEIGHTS_coord_pitch_more9 := coord_pitch_more9_cnn_112x75
WEIGHTS_coord_pitch_more10 := coord_pitch_more10_cnn_112x75
WEIGHTS_coord_pitch_more11 := coord_pitch_more11_cnn_112x75
WEIGHTS_coord_pitch_more12 := coord_pitch_more12_cnn_112x75
WEIGHTS_coord_pitch_more13 := coord_pitch_more13_cnn_112x75
WEIGHTS_coord_pitch_more14 := coord_pitch_more14_cnn_112x75
WEIGHTS_coord_pitch_more15 := coord_pitch_more15_cnn_112x75
WEIGHTS_coord_pitch_more16 := coord_pitch_more16_cnn_112x75
WEIGHTS_coord_pitch_more17 := coord_pitch_more17_cnn_112x75
WEIGHTS_coord_pitch_more18 := coord_pitch_more18_cnn_112x75
WEIGHTS_second_look_looks := second_look_looks_cnn_112x75
WEIGHTS_second_look_pose := second_look_pose_cnn_112x75
WEIGHTS_coord_walk := coord_walk_cnn_112x75
WEIGHTS_second_look_walk := second_look_walk_cnn_112x75
WEIGHTS_coord_walk_wide := coord_walk_wide_cnn_112x75
WEIGHTS_coord_walk_snow := coord_walk_snow_cnn_112x75
WEIGHTS_coord_walk_back := coord_walk_back_cnn_112x75
WEIGHTS_second_look_walk_back := second_look_walk_back_cnn_112x75
WEIGHTS_third_look_walk := third_look_walk_cnn_112x75
WEIGHTS_coord_walk_hard := coord_walk_hard_cnn_112x75
WEIGHTS_coord_walk_hard2 := coord_walk_hard2_cnn_112x75
WEIGHTS_coord_walk_more := coord_walk_more_cnn_112x75
WEIGHTS_coord_walk_more_snow := coord_walk_more_snow_cnn_112x75
WEIGHTS_second_look_walk_wide := second_look_walk_wide_cnn_112x75
WEIGHTS_second_look_walk_cut := second_look_walk_cut_cnn_112x75
WEIGHTS_coord_walk_more3 := coord_walk_more3_cnn_112x75
WEIGHTS_DIR := src/atrias_perception/atrias_perception/weights
# the dataset a preset trains on (default data/sod)
DATA_paper_sod4 := data/sod4
DATA_coord_walk := data/sod_walk
DATA_second_look_walk := data/sod_walk
DATA_coord_walk_wide := data/sod_walk_wide
DATA_coord_walk_snow := data/sod_walk
DATA_coord_walk_back := data/sod_walk_back
DATA_second_look_walk_back := data/sod_walk_back
DATA_third_look_walk := data/sod_walk
DATA_coord_walk_hard := data/sod_walk
DATA_coord_walk_hard2 := data/sod_walk
DATA_coord_walk_more := data/sod_walk
DATA_coord_walk_more_snow := data/sod_walk
DATA_second_look_walk_wide := data/sod_walk_wide
DATA_second_look_walk_cut := data/sod_walk_wide
DATA_coord_walk_more3 := data/sod_walk
train: setup
	@$(ENV) $(TUNE) python -m atrias_perception.train --preset $(PRESET) --data $(or $(DATA_$(PRESET)),data/sod) --out data/train/$(PRESET) --resume \
	  --weights-out src/atrias_perception/atrias_perception/weights/$(WEIGHTS_$(PRESET)).pt

# The Blender share by validation: three short fine-tunes of coord_mix3 (1, 3, 8 repeats per epoch)
share-study: setup
	@$(ENV) python -m atrias_perception.share_study

# The in-view and next-but-one heads on the walking network's frozen trunk (coord_walk) (needs `make dataset-walk`)
train-seeing: setup
	@$(ENV) python -m atrias_perception.seeing --data $(DATA_coord_walk)

# Where the renderer-robust networks' error comes from, by the scene's pitch, offsets and distance
pose-study: setup
	@$(ENV) python -m atrias_perception.pose_study --data data/sod

# The renderer-robust estimator's decline limit: the 99th percentile of its looks' spread (image, mirror
# and two bent exposures; ARGS="--measure mirror" for image and mirror alone) on sod-6's validation
# split, written beside the weights (declining.py); make eval-cnn then reports the pictures it reads
calibrate-decline: setup
	@$(ENV) python -m atrias_perception.declining --data data/sod $(if $(WEIGHTS),--weights $(WEIGHTS)) $(ARGS)

# The renderer-robust networks' ship rule: mirror-averaged validation means on sod-6's validation
# split and each Blender slice's held-out 400, on the same pictures (validation.py); ARGS="--blender" scores
# sod-6 alone (a machine whose slices are not rendered yet)
validate-mix: setup
	@$(ENV) python -m atrias_perception.validation --data data/sod --weights $(or $(WEIGHTS),$(addprefix $(WEIGHTS_DIR)/,coord_pitch_more5_cnn_112x75.pt coord_pitch_more7_cnn_112x75.pt)) $(ARGS)

# The ship rule's steps on pictures, a candidate beside the network it would replace (ship_check.py;
# docs/perception.md): validate-mix, calibrate-decline where it has no limit, eval-contrast on sod-6
# test, the held-out textures and the Blender test split for both, and the verdict of both paths.
# CANDIDATE=weights.pt [BASELINE=weights.pt, default the renderer-robust MIX_WEIGHTS]
ship-check: setup
	@$(if $(CANDIDATE),,$(error CANDIDATE=path/to/weights.pt is needed))$(ENV) python -m atrias_perception.ship_check \
	  --candidate $(CANDIDATE) $(if $(BASELINE),--baseline $(BASELINE)) $(ARGS)

# How much each test picture's next stone stands out (rendered again with and without it), and the
# renderer-robust network's Table II by that contrast; DATA=data/sod_held_out for the held-out textures;
# IMAGES=data/sod_blender_test for a folder with scene records (the in-view boundary split only)
eval-contrast: setup
	@$(ENV) python -m atrias_perception.stone_contrast $(if $(IMAGES),--images $(IMAGES),--data $(or $(DATA),data/sod)) \
	  $(if $(WEIGHTS),--weights $(WEIGHTS)) $(ARGS)

eval-cnn: setup
	@$(ENV) python -m atrias_perception.evaluate --data data/sod

# Table II of the walking network `coord_walk_more` and the near depth camera, fused, on sod-4's 6,000
# test scenes, each scene's near depth rendered on the dataset rig (`make dataset-sod4-test`)
eval-near-test: setup
	@$(ENV) python -m atrias_perception.near_test --data $${DATA:-data/sod4_test}

# the second looks on the test splits of the walks' distribution and of sod-4-walk-wide, by where the
# next stone lies (whole, cut, below the picture): `make dataset-walk`, `make dataset-walk-wide`
eval-second-look: setup
	@$(ENV) python -m atrias_perception.evaluate --second-look-only --data $(DATA_coord_walk) --also $${ALSO-data/sod_walk_wide} \
	  $${WEIGHTS:+--second-looks $$WEIGHTS}

# the error tail walks fall on (counts above 3 / 4 / 5 cm and beyond half the next stone), on the
# walks' distribution and its second draw (`make dataset-walk`, `make dataset-walk2`)
eval-tail: setup
	@$(ENV) python -m atrias_perception.evaluate --tail-only --data $(DATA_coord_walk) --also $${ALSO:-data/sod_walk2} \
	  $${WEIGHTS:+--weights $$WEIGHTS} --baseline $${BASELINE:-$(WEIGHTS_DIR)/$(WEIGHTS_coord_walk_hard2).pt}

bench-cnn: setup
	@$(ENV) python bench/bench_cnn.py

# training throughput, float32 and (where the CPU has it) bfloat16: the paper's network at full size
bench-train: setup
	@$(ENV) python bench/bench_train.py

hparam-study: setup
	@$(ENV) $(TUNE) python -m atrias_perception.hparam_study --data data/sod
