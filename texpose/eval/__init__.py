"""Pose metrics (ADD, ADD-S, proj-2D, 5cm5deg, AUC), image metrics and overlays."""
from .evaluate import EvalConfig, EvalReport, evaluate
from .pose_metrics import AdiMetric, add_error, adi_error, auc, proj2d_error, re_te, recall, recall_curve
