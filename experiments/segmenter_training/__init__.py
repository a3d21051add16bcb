"""Training and held-out evaluation of the segmenter (``cipher train-segmenter``).

Modules, in the data's order: ``config`` (``TrainConfig``), ``scenes`` (the scene recipe, generation, loading),
``step`` (augmentation, class weights, the loss, one optimisation step), ``scoring`` (predictions, the 2D
scores, the logit calibration), ``real_boxes`` (boxes found on real stills), ``defects_3d`` (the 3D defect scores on reconstructed pairs), ``training``
(``train``: the whole job, resumable) and ``card`` (the model card).

Data: scenes made by the generator (``synth``), realistic camera preset, pinhole images and their exact label
masks; three training scenes in four are rendered by Workbench (the fast mode), one in four by Cycles (k % 8 in 1,
6), so that the network sees path-traced light too. Scene k of a split uses seed ``SEED_BASE[split] + k``; every
other setting of the scene is drawn from ``numpy.random.default_rng(seed)`` by ``scenes.scene_overrides`` (recipe
below), so a scene is the same wherever it is generated:
- shape circular / box alternating (k even / odd), path dolly / pan / tilt (``PATHS``, cycling every two
  scenes; the held-out splits start elsewhere in the cycle so their shape-path pairs come in another order);
- defects turned up: 2-4 corrosion patches and 1-3 poles (none in one scene of eight, for each, so the network
  also sees scenes without them), 0-2 dents (deformation), 0-3 debris;
- start 1-12 m into the culvert, light 25-80 W, uneven lighting 0-0.8 in half the scenes, 0-2 hanging lights,
  open ends in one scene of five, and whatever the generator draws from the seed (size, material, invert,
  camera height, pitch ...);
- frames 1/3 s apart (``fps`` 3) so one scene gives views that differ, with the shutter shortened to 0.15 of the
  frame time so the exposure and therefore the motion blur are the realistic preset's at its 10 fps (50 ms).
Crawler runs (split ``crawler``, seeds 60000+k, ``scenes._crawler_overrides``) are trained on as well: a CCTV
crawler's ``inspection`` run of 2-3.5 m filmed at 0.5 fps by the ``cctv`` camera (exposure 28 ms, progressive),
joints 3-10 cm wide, 2-6 debris rocks; ``crawler_frames`` of each, evenly spaced; their OSD pixels are ignored by
the loss (``scenes.IGNORE``). Wide-joint scenes (split ``joints``, seeds 70000+k) are the training recipe with
joints 5-15 cm wide, 0.5-3 cm deep and 1-2.5 m apart, as real joints are (the generator's default is a 3 cm groove);
validation crawler runs (``crawler_val``, seeds 80000+k) are the crawler recipe on other seeds, added to the
calibration's frames.

Splits (seed ranges): ``train`` 10000+k; ``crawler`` 60000+k (above); ``val`` 50000+k (the training recipe, other seeds: the per-class logit
offsets are calibrated on it); ``heldout`` 20000+k (other seeds, hence other sizes, materials, defect
layouts and lighting, and shape-path pairs in another order); ``cycles`` 30000+k (the held-out recipe rendered by
Cycles, to measure the gap between the render engines); ``defects3d`` 40000+k: 17-frame dolly or tilt videos at
the realistic preset's own 10 fps, reconstructed from the pair that CIPHER's selection picks (as ``cipher run``
would) to score the 3D defect list.

Training: cross-entropy weighted per class by ``class_weights`` (the class's pixel frequency in the training set to
the power -``weight_power``, normalised to a mean weight of 1 over the pixels, clipped to [0.05, 30]) plus
``jaccard`` x ``soft_jaccard_loss``; AdamW with a one-cycle schedule; augmentations: horizontal flips, gamma,
brightness, per-channel gain, Gaussian noise, occasional blur, and a random crop of ``crop_width`` columns (full
height: the floor stays at the bottom); with ``appearance`` the wide randomisation for real footage too (zoom,
real pipes' colours, each class its own colour, an off-centre lamp, exposure clipping, chroma bleed, JPEG: see
``step.augment``); with ``joint_tone`` (``debris_tone``) the joints' (debris') pixels get a brightness and tint of their
own in that share of the samples (``step.tone_class``: a real joint's darker or lighter band; white stones,
yellow-orange lumps). ``init``: weights to start from (fine-tuning) instead of a random initialisation. Reproducible: ``torch.manual_seed(seed)`` before the weights are made, and
the order and augmentations of epoch e from ``numpy.random.default_rng([seed, e])``. After every epoch (and on
Ctrl-C) the state is saved atomically in ``checkpoint.pt``; the same command resumes from it. Afterwards
``scoring.calibrate_offsets`` picks per-class logit offsets that maximise the validation mIoU (a loss weighted for
rare classes over-predicts them, which costs IoU) and adds them to the head's bias.

Held-out scores (``scoring.evaluate_2d``): a confusion matrix summed over every pixel of every held-out frame; per
class IoU = TP / (TP + FP + FN); the headline mIoU is the mean over the classes present in the held-out truth except
deformation. Deformation is geometry without colour (a dent in the wall, the wall's own albedo): the network can
only see it through shading; its IoU is reported on its own and in ``miou_all`` (every present class). 2D defect
recall: a true defect instance with at least ``MIN_INSTANCE_PX`` pixels in a frame counts as found when at least a
third of its pixels are predicted as its class. ``defects_3d.evaluate_3d``: the defect list of
``semantics.fusion.defects`` on the reconstructed pairs against the scene's defects
(``semantics.fusion.defect_scores``: 0.3 m along the axis, 1 h). ``real_boxes``: the share of the real sewer
stills' joint and obstacle boxes found (a test set: nothing is chosen on it).
"""
