/* Reader of the controller's design data file (layout: ihmpc_fmu/native/design.py, version 1). */
#ifndef IHMPC_DATA_H
#define IHMPC_DATA_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#define IHMPC_DATA_VERSION 1

typedef struct ihmpc_data ihmpc_data;

/* Parse a file image (copied); NULL on error with a message in err. */
ihmpc_data* ihmpc_data_parse(const void* image, size_t length, char* err, size_t errlen);
/* Read and parse a file; NULL on error with a message naming the file and the cause. */
ihmpc_data* ihmpc_data_load(const char* path, char* err, size_t errlen);
void ihmpc_data_free(ihmpc_data* data);
/* Entry `name` as a row-major rows x cols matrix, or NULL when absent. */
const double* ihmpc_data_get(const ihmpc_data* data, const char* name, int* rows, int* cols);

#ifdef __cplusplus
}
#endif
#endif
