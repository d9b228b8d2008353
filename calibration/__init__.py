"""Field tools: tune the perception gate and the detector confidence threshold from logged runs."""
