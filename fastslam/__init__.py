"""fastslam: the numerical core of fastslam-cloud.

FastSLAM 2.0 (Montemerlo et al., IJCAI 2003) vectorised over particles, the simulator,
dataset readers, metrics and the offline runner. The numerical modules import neither
zenoh nor rerun, so they are testable with no network.
"""

__version__ = "0.1.0"
