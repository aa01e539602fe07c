"""Policy networks of the vision tasks: pure JAX functions of a flat float32 parameter vector.

One home for the CNN, MLP and U-Net code; tasks pick a layout and keep theta flat (envs.task).
"""

from envs.policies.conv_passes import conv2d, conv_transpose2d
from envs.policies.layout import ParamLayout
from envs.policies.nets import Network, make_cnn_policy, make_mlp, make_unet

__all__ = ["Network", "ParamLayout", "conv2d", "conv_transpose2d", "make_cnn_policy",
           "make_mlp", "make_unet"]
