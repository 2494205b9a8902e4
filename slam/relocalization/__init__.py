"""Global relocalization in a saved map (:mod:`slam.relocalization.relocalizer`, ``slam
relocalize``) and multi-session maps joined by consistent relocalizations
(:mod:`slam.relocalization.multisession`, ``slam run --map``)."""
