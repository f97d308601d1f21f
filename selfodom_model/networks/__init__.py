"""SelfOdom networks: PoseNet (visual-inertial relative pose), DepthNet (monocular depth), ResNet18."""

from .depthnet import DepthNet, disp_to_depth
from .posenet import PoseNet
from .resnet import ResNet18, ResNetEncoder, load_imagenet_weights

__all__ = ["PoseNet", "DepthNet", "ResNetEncoder", "ResNet18", "load_imagenet_weights", "disp_to_depth"]
