"""Step 1 of the method: a Bayesian segmentation network's label and uncertainty per pixel.

segnet: the paper's MC-dropout Bayesian SegNet; efficientnet and efficient_unet: a U-Net on an
ImageNet-pretrained EfficientNet-Lite0 encoder; networks: the one registry of every network a checkpoint
may hold, deep ensembles included; checkpoint: saving and loading them; mc_dropout: T stochastic passes
(MC dropout, test-time augmentation, ensemble members) reduced to per-pixel statistics; onednn: a conv and
its activation as one oneDNN call at inference; precision: fp32 or bf16, whichever a short probe measures
faster for the prepared network (precision auto); calibration:
temperature scaling; adaptation: label-free adaptation to the mosaic (colour moments, AdaBN); datasets:
labelled training images and their windows; training: fitting a network; fine_tuning: adapting a trained
network to the mosaic from sparse labels drawn on it; scores: IoU, calibration and cross-entropy against
ground truth; novelty: how unlike the training data a pixel is (class-conditional Gaussians on the network's
features, fitted on the training images, stored in the checkpoint).

Names load lazily (scikit-image's lazy_loader), so importing this package does not import torch until a
name is used.
"""

import lazy_loader

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__,
    submod_attrs={
        'adaptation': [
            'adapt_batchnorm', 'apply_lut', 'channel_quantiles', 'colour_lut', 'grid_windows', 'moments_lut',
            'window_grid'
        ],
        'calibration': ['calibrate_checkpoint', 'fit_temperature', 'stored_temperature'],
        'checkpoint': ['CheckpointError', 'check_archive', 'load_checkpoint', 'save_checkpoint'],
        'datasets': [
            'APPEARANCE_EFFECTS', 'GeoTiffPair', 'MaskFolder', 'MaskImage', 'RandomWindows', 'ValidationTiles',
            'decode_color_mask', 'labelled_images', 'pixel_statistics', 'shift_appearance', 'split_by_image'
        ],
        'efficient_unet': ['EfficientLite2UNet', 'EfficientUNet'],
        'fine_tuning': ['adaptation_loss', 'fine_tune', 'held_out_features', 'held_out_scores'],
        'efficientnet': [
            'EfficientNetLite', 'EncoderWeightsError', 'VARIANTS', 'imagenet_encoder_state', 'imagenet_weights_path',
            'map_encoder_keys', 'same_padding'
        ],
        'mc_dropout': [
            'VIEWS', 'default_passes', 'deterministic_predict', 'first_argmax', 'inference_model', 'mc_dropout',
            'resolve_precision', 'sample_generators', 'unview', 'view'
        ],
        'networks': ['DeepEnsemble', 'build_model', 'ensemble_of'],
        'novelty': [
            'CLASSIFIER', 'NoveltyError', 'NoveltyStatistics', 'classifier_features', 'feature_count', 'feature_stride', 'fit_novelty',
            'fit_novelty_checkpoint', 'novelty_from_features', 'novelty_map', 'smoothed', 'stored_novelty', 'whitening'
        ],
        'onednn': ['ConvAct'],
        'precision': ['PRECISIONS', 'check_precision', 'measured_precision', 'native_bf16', 'probe', 'probe_key', 'probe_timings'],
        'scores': ['Scores'],
        'segnet': ['BayesianSegNet', 'Features'],
        'training': ['file_sha256', 'median_frequency_weights', 'segmentation_metrics', 'train'],
    },
)
