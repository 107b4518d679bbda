// satbake.native.groundtruth: (being ported from numba)
#include "common.hpp"

NB_MODULE(groundtruth, m) {
  satbake::bind_threads(m);
}
