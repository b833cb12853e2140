// ViSP's tutorial-ibvs-4pts as a timed closed loop: the peer row of benches/bench_stack_ibvs.py.
//
// Task: a free-flying camera servoed on the four corners of a 0.2 m square, start
// cMo = (0.15, -0.1, 1 m, θu = (10°, -10°, 50°)), goal cdMo = (0, 0, 0.75 m, 0),
// λ = 0.5, eye-in-hand, interaction at the current features, pseudo-inverse.
// One law evaluation = 4 vpPoint::track + 4 vpFeatureBuilder::create + computeControlLaw.
// The camera pose is integrated by the exponential map (as vpSimulatorCamera does), dt = 0.01.
//
//   ibvs_4pts [steps=2000] [repeats=7] [velocities=5]
//
// Prints, one per line: `velocity k vx vy vz wx wy wz` (camera frame, the first steps),
// `final_cMo tx ty tz tux tuy tuz`, `law_ns` and `step_ns` (one value per repeat) and
// `median_law_ns`, `median_step_ns`. Single-threaded.

#include <visp3/core/vpExponentialMap.h>
#include <visp3/core/vpHomogeneousMatrix.h>
#include <visp3/core/vpPoint.h>
#include <visp3/core/vpPoseVector.h>
#include <visp3/visual_features/vpFeatureBuilder.h>
#include <visp3/visual_features/vpFeaturePoint.h>
#include <visp3/vs/vpServo.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <vector>

namespace {

using Clock = std::chrono::steady_clock;

struct Run {
  double law_ns;   // per law evaluation
  double step_ns;  // per loop step: the law and the pose integration
};

// One closed loop of `steps` samples; prints the first `velocities` velocities if asked.
Run closed_loop(int steps, int velocities) {
  const double dt = 0.01;
  vpHomogeneousMatrix cdMo(0, 0, 0.75, 0, 0, 0);
  vpHomogeneousMatrix cMo(0.15, -0.1, 1., vpMath::rad(10), vpMath::rad(-10), vpMath::rad(50));
  vpPoint point[4];
  point[0].setWorldCoordinates(-0.1, -0.1, 0);
  point[1].setWorldCoordinates(0.1, -0.1, 0);
  point[2].setWorldCoordinates(0.1, 0.1, 0);
  point[3].setWorldCoordinates(-0.1, 0.1, 0);

  vpServo task;
  task.setServo(vpServo::EYEINHAND_CAMERA);
  task.setInteractionMatrixType(vpServo::CURRENT, vpServo::PSEUDO_INVERSE);
  task.setLambda(0.5);
  vpFeaturePoint p[4], pd[4];
  for (int i = 0; i < 4; i++) {
    point[i].track(cdMo);
    vpFeatureBuilder::create(pd[i], point[i]);
    point[i].track(cMo);
    vpFeatureBuilder::create(p[i], point[i]);
    task.addFeature(p[i], pd[i]);
  }

  vpHomogeneousMatrix wMc;  // the world frame is the start camera frame
  const vpHomogeneousMatrix wMo = wMc * cMo;
  Clock::duration law{0};
  const Clock::time_point start = Clock::now();
  for (int k = 0; k < steps; k++) {
    const Clock::time_point t0 = Clock::now();
    for (int i = 0; i < 4; i++) {
      point[i].track(cMo);
      vpFeatureBuilder::create(p[i], point[i]);
    }
    const vpColVector v = task.computeControlLaw();
    law += Clock::now() - t0;
    if (k < velocities) {
      std::printf("velocity %d", k);
      for (unsigned j = 0; j < 6; j++) std::printf(" %.17g", v[j]);
      std::printf("\n");
    }
    wMc = wMc * vpExponentialMap::direct(v, dt);
    cMo = wMc.inverse() * wMo;
  }
  const Clock::duration total = Clock::now() - start;
  if (velocities > 0) {
    const vpPoseVector pose(cMo);
    std::printf("final_cMo");
    for (unsigned j = 0; j < 6; j++) std::printf(" %.17g", pose[j]);
    std::printf("\n");
  }
  const auto ns = [steps](Clock::duration d) {
    return std::chrono::duration<double, std::nano>(d).count() / steps;
  };
  return {ns(law), ns(total)};
}

double median(std::vector<double> x) {
  std::sort(x.begin(), x.end());
  const size_t n = x.size();
  return n % 2 ? x[n / 2] : 0.5 * (x[n / 2 - 1] + x[n / 2]);
}

void print_all(const char *name, const std::vector<double> &x) {
  std::printf("%s", name);
  for (double v : x) std::printf(" %.1f", v);
  std::printf("\nmedian_%s %.1f\n", name, median(x));
}

}  // namespace

int main(int argc, char **argv) {
  const int steps = argc > 1 ? std::atoi(argv[1]) : 2000;
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 7;
  const int velocities = argc > 3 ? std::atoi(argv[3]) : 5;
  if (steps < 1 || repeats < 1 || velocities < 0) {
    std::fprintf(stderr, "usage: ibvs_4pts [steps>=1] [repeats>=1] [velocities>=0]\n");
    return 2;
  }
  closed_loop(steps, velocities);  // warm-up, and the velocities for the agreement check
  std::vector<double> law, step;
  for (int r = 0; r < repeats; r++) {
    const Run run = closed_loop(steps, 0);
    law.push_back(run.law_ns);
    step.push_back(run.step_ns);
  }
  print_all("law_ns", law);
  print_all("step_ns", step);
  return 0;
}
