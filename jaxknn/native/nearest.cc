// Fused neighbourhood search for the CPU: distances, neighbourhood sums and top-k in one pass.
//
// For each test configuration b and neighbourhood p, the k rows i with the smallest
//   Delta_p(b, i) = sum_{slot m} [mask[p, m]] d[index[p, m], i],  d[r, i] = |T_b[r] - P[i, r]|,
// over the training rows i with train_mask[b, i] (every other row counts as +inf), in ascending
// (Delta, i) order: exactly what lax.top_k(-Delta, k) gives, ties to the lower row included.
// Slot 0 is the robot itself; members are added in slot order, as jaxknn.search does.
//
// The training axis is processed in tiles whose distances (n x kTile) stay in the L2 cache, and
// each neighbourhood keeps its k best (value, row) pairs in a sorted array, so one pass over the
// history does the distances, the sums and the selection; nothing (n, N)-sized is written.
//
// Shapes (leading batch dimensions flattened; a batch of one is broadcast):
//   targets (B, n, 2), train_mask (B or 1, N), x and y (n, N), index and slot_mask (n, M)
//   -> rows (B, n, k) int32.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int64_t kTile = 256;  // training rows per tile: n * kTile distances in cache
constexpr int64_t kBlock = 16;  // rows checked against the k-th best at once (one vector)

// The k best (value, row) pairs of one neighbourhood, kept sorted in (value, row) order.
// Rows arrive in increasing order, so a new pair goes after every kept pair of equal value
// (except the initial (inf, sentinel) fill, which keeps lax.top_k's order for masked rows).
template <typename T>
struct Best {
  T* value;
  int32_t* row;
  int64_t k;

  void insert(T v, int32_t r) {
    int64_t at = 0;
    if (v < std::numeric_limits<T>::infinity()) {
      for (int64_t j = 0; j < k; ++j) at += value[j] <= v;  // one vector pass (sorted values)
    } else {
      while (at < k && (value[at] < v || row[at] < r)) ++at;
    }
    std::copy_backward(value + at, value + k - 1, value + k);
    std::copy_backward(row + at, row + k - 1, row + k);
    value[at] = v;
    row[at] = r;
  }
};

template <typename T>
void search_one(const T* target, const bool* train_mask, const T* x, const T* y,
                const int32_t* index, const bool* slot_mask, int64_t n, int64_t n_rows,
                int64_t n_slots, int64_t k, int32_t* rows_out) {
  const T inf = std::numeric_limits<T>::infinity();
  std::vector<T> distance(n * kTile);
  std::vector<T> excluded(kTile);  // 0 on training rows, +inf elsewhere
  std::vector<T> delta(kTile);
  std::vector<T> best_value(n * k, inf);
  std::vector<int32_t> best_row(n * k, std::numeric_limits<int32_t>::max());

  for (int64_t start = 0; start < n_rows; start += kTile) {
    const int64_t width = std::min(kTile, n_rows - start);
    for (int64_t i = 0; i < width; ++i) excluded[i] = train_mask[start + i] ? T(0) : inf;
    for (int64_t r = 0; r < n; ++r) {
      const T tx = target[2 * r], ty = target[2 * r + 1];
      const T* __restrict xr = x + r * n_rows + start;
      const T* __restrict yr = y + r * n_rows + start;
      const T* __restrict off = excluded.data();
      T* __restrict dr = distance.data() + r * kTile;
      for (int64_t i = 0; i < width; ++i) {
        const T dx = xr[i] - tx, dy = yr[i] - ty;
        dr[i] = std::sqrt(dx * dx + dy * dy) + off[i];  // +inf carries into every Delta
      }
    }
    for (int64_t p = 0; p < n; ++p) {
      T* __restrict sum = delta.data();
      const T* __restrict own = distance.data() + p * kTile;
      for (int64_t i = 0; i < width; ++i) sum[i] = own[i];
      for (int64_t m = 1; m < n_slots; ++m) {
        if (!slot_mask[p * n_slots + m]) continue;
        const T* __restrict member =
            distance.data() + static_cast<int64_t>(index[p * n_slots + m]) * kTile;
        for (int64_t i = 0; i < width; ++i) sum[i] += member[i];
      }

      Best<T> best{best_value.data() + p * k, best_row.data() + p * k, k};
      for (int64_t i0 = 0; i0 < width; i0 += kBlock) {
        const int64_t i1 = std::min(width, i0 + kBlock);
        const T worst = best.value[k - 1];
        int candidates = 0;
        for (int64_t i = i0; i < i1; ++i) candidates += sum[i] <= worst;
        if (candidates == 0) continue;
        for (int64_t i = i0; i < i1; ++i) {
          const int32_t row = static_cast<int32_t>(start + i);
          const T last = best.value[k - 1];
          if (sum[i] < last || (sum[i] == last && row < best.row[k - 1])) best.insert(sum[i], row);
        }
      }
    }
  }
  std::copy(best_row.begin(), best_row.end(), rows_out);
}

template <typename Buffer>
int64_t dim(const Buffer& buffer, int64_t from_end) {
  auto dims = buffer.dimensions();
  return dims[dims.size() - from_end];
}

template <ffi::DataType D>
ffi::Error nearest_rows(ffi::Buffer<D> targets, ffi::Buffer<ffi::PRED> train_mask,
                        ffi::Buffer<D> x, ffi::Buffer<D> y, ffi::Buffer<ffi::S32> index,
                        ffi::Buffer<ffi::PRED> slot_mask, ffi::ResultBuffer<ffi::S32> rows) {
  using T = ffi::NativeType<D>;
  if (x.dimensions().size() < 2 || index.dimensions().size() < 2 ||
      rows->dimensions().size() < 2) {
    return ffi::Error::InvalidArgument("nearest_rows: arrays of rank >= 2 expected");
  }
  const int64_t n = dim(x, 2), n_rows = dim(x, 1), n_slots = dim(index, 1), k = dim(*rows, 1);
  const int64_t batch = static_cast<int64_t>(targets.element_count()) / (2 * n);
  const int64_t mask_batch = static_cast<int64_t>(train_mask.element_count()) / n_rows;
  if (static_cast<int64_t>(x.element_count()) != n * n_rows ||
      static_cast<int64_t>(y.element_count()) != n * n_rows ||
      static_cast<int64_t>(index.element_count()) != n * n_slots ||
      static_cast<int64_t>(slot_mask.element_count()) != n * n_slots) {
    return ffi::Error::InvalidArgument(
        "nearest_rows: the history and the neighbourhoods must not be batched");
  }
  if (static_cast<int64_t>(targets.element_count()) != batch * n * 2 ||
      (mask_batch != 1 && mask_batch != batch) ||
      static_cast<int64_t>(rows->element_count()) != batch * n * k || k > n_rows || k < 1) {
    return ffi::Error::InvalidArgument("nearest_rows: inconsistent shapes");
  }
  for (int64_t b = 0; b < batch; ++b) {
    search_one<T>(targets.typed_data() + b * n * 2,
                  train_mask.typed_data() + (mask_batch == 1 ? 0 : b * n_rows), x.typed_data(),
                  y.typed_data(), index.typed_data(), slot_mask.typed_data(), n, n_rows, n_slots,
                  k, rows->typed_data() + b * n * k);
  }
  return ffi::Error::Success();
}

}  // namespace

#define JAXKNN_NEAREST_BINDING(D)          \
  ffi::Ffi::Bind()                         \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<ffi::PRED>>()       \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<ffi::PRED>>()       \
      .Ret<ffi::Buffer<ffi::S32>>()

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxknnNearestF32, nearest_rows<ffi::F32>,
                              JAXKNN_NEAREST_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxknnNearestF64, nearest_rows<ffi::F64>,
                              JAXKNN_NEAREST_BINDING(ffi::F64));
