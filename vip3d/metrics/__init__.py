"""Evaluation metrics, pure numpy: prediction (minADE/minFDE/MR), EPA, detection mAP, tracking AMOTA.

Each function documents its array shapes and units; none of them reads files or knows about torch.
"""
