"""vip3d package."""
