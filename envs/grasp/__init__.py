"""Grasping tasks (grasp_box, grasp_mug): a U-Net predicts grasp affordance from a depth image."""
