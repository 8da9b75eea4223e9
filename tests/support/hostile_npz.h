#pragma once
// npy and npz files holding what the project's writers refuse (NaN, Inf), for the tests of
// what readers make of them.
#include <map>
#include <string>

#include "core/files.h"
#include "format/zip.h"
#include "io/npy.h"

namespace sage::test {

inline void write_unchecked_npy(const std::string& path, const at::Tensor& tensor) {
  write_file_atomic(path, io::serialize_npy(tensor));
}

inline void write_unchecked_npz(const std::string& path, const std::map<std::string, at::Tensor>& arrays,
                                const std::map<std::string, std::string>& strings = {}) {
  format::ZipWriter zip;
  for (const auto& [key, tensor] : arrays) zip.add(key + ".npy", io::serialize_npy(tensor));
  for (const auto& [key, value] : strings) zip.add(key + ".npy", io::serialize_npy_string(value));
  zip.write(path);
}

}  // namespace sage::test
