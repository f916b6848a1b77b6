"""ATE and RPE of an estimated trajectory against a reference, by evo (Grupp, "evo: Python
package for the evaluation of odometry and SLAM", 2017), as `evo_ape tum REF EST --align` and
`evo_rpe tum REF EST --delta 1 --delta_unit m` compute them. Prints one JSON object.

usage: evo_scores.py REFERENCE.tum ESTIMATE.tum
"""
import json
import sys

from evo.core import metrics, sync
from evo.tools import file_interface


def main():
    ref = file_interface.read_tum_trajectory_file(sys.argv[1])
    est = file_interface.read_tum_trajectory_file(sys.argv[2])
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.001)
    rpe = metrics.RPE(
        metrics.PoseRelation.translation_part,
        delta=1.0,
        delta_unit=metrics.Unit.meters,
        all_pairs=False,
    )
    rpe.process_data((ref, est))
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    out = {
        "poses": ref.num_poses,
        "ate_rmse_m": ape.get_statistic(metrics.StatisticsType.rmse),
        "ate_max_m": ape.get_statistic(metrics.StatisticsType.max),
        "rpe_rmse_m": rpe.get_statistic(metrics.StatisticsType.rmse),
        "rpe_mean_m": rpe.get_statistic(metrics.StatisticsType.mean),
        "rpe_pairs": len(rpe.error),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
