#pragma once
// The body of a model trained on Bandai-Namco motion (models/sage-small.sage's
// meta.skeleton_offsets, rounded): every bone along its joint's local x, so that its rest pose
// is a straight line lying flat. The T-pose tests turn it upright.
#include <array>

namespace sage::test {

constexpr std::array<std::array<double, 3>, 22> kLyingBodyOffsets = {
    {{0, 0, 0.9},    {-0.022, -0.065, 0}, {-0.022, 0.065, 0}, {0.157, 0, 0},        {0.391, 0, 0},
     {-0.391, 0, 0}, {0, 0, 0},           {0.41, 0, 0},       {-0.41, 0, 0},        {0.09, -0.004, 0},
     {0.117, 0, 0},  {-0.117, 0, 0},      {0.164, 0, 0},      {0.13, -0.002, 0.05}, {0.13, -0.002, -0.05},
     {0.065, 0, 0},  {0.054, 0, 0},       {-0.054, 0, 0},     {0.243, 0, 0},        {-0.243, 0, 0},
     {0.223, 0, 0},  {-0.223, 0, 0}}};

}  // namespace sage::test
