# Material classification (paper 4.1, Fig. 4): plastic / wood / metal, 19 interactions per
# sequence. DensePhysNet trained on sliding + collision (env materials) and on sliding only
# (env materials_slide); a linear SVM on per-pixel features at the last step inside object
# silhouettes found by OpenCV background subtraction of the depth (not the simulator's
# segmentation), trained on `train_pixels` pixels from `train_sequences` train-split sequences
# and tested on `test_pixels` pixels from `test_sequences` test-split sequences (novel shapes),
# and on every silhouette pixel of those sequences; R_v of the slide + collide model is the
# no-interaction baseline. t-SNE of `tsne_pixels` test pixels per representation (first seed).
# Keys, defaults and meanings: densephys.config.ExperimentConfig (seeds, results_dir, jobs, ...),
# this experiment's own keys: densephys.config.MaterialsExperimentConfig.
defaults:
  - /densephys_schema/experiment_materials@_here_   # MaterialsExperimentConfig: every key, its type
  - _self_
name: materials
title: "Material classification: linear SVM accuracy on pixel features"
# a run record is used only when it holds this experiment's numbers for the same values of these keys
record_products: [train_sequences, train_pixels, test_sequences, test_pixels, tsne_pixels, svm_C]
run_overrides:
  # 19 steps per sequence: 500 train sequences (9500 frames per epoch, the frames of ~1000
  # slide_collide sequences); batches of 8 sequences hold the frames of the main job's 16 x 9
  # (with 16, too few optimizer steps: the flow error stayed at the zero-flow baseline's).
  # 14 epochs, not the scale's 7: R_p's accuracy rose markedly (docs/config-history.md)
  cpu: [scale.train_sequences=500, scale.test_sequences=200, probe.per_step=false, train.epochs=14]
  smoke: [probe.per_step=false]
runs:
  - {env: materials, model: densephysnet}
  - {env: materials_slide, model: densephysnet}
train_sequences: 100
train_pixels: 1000
test_sequences: 100
test_pixels: 100
tsne_pixels: 1000
svm_C: 1.0
paper:            # accuracy, %
  R_v: 34.0
  R_p_slide: 69.0
  R_p_slide_collide: 88.0
