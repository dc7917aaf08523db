"""Reading SimScenes datasets with other tools: `devkit_compat` for nuscenes-devkit."""
