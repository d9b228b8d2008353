# go1 without a GPU (a CPU-only robot computer or a laptop): the CPU chain that holds the 2 Hz tick
# (issue 24). YOLO-World at 320, masks cut from each box by depth instead of MobileSAM (whose
# encoder alone takes over a second on two cores), and the detector in its own worker: every tick
# maps its own frame with its CLIP relevance, and applies the latest finished detector result once,
# at the depth and pose of the frame that result was computed on.
# What it gives up against go1: mask boundaries (box and depth window, not SAM's outline;
# edge/perception/depth_mask.py), detection latency (results up to one detector period old;
# edge/perception/async_detector.py), and small or far objects that YOLO-World misses at 320.
extends: go1
perception:
  input_size: 320
  mask: depth_box          # no SAM model is loaded: the manifest's SAM files may be absent
  async_detector: true
onnx:
  providers: cpu
