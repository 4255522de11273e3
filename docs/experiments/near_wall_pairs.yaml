pairs:
- goal:
  - 11.53
  - 4.89
  start: &id001
  - 8.05
  - 8.61
- goal:
  - 11.43
  - 4.89
  start: *id001
- goal:
  - 11.33
  - 4.89
  start: *id001
- goal:
  - 11.23
  - 4.89
  start: *id001
- goal:
  - 11.13
  - 4.89
  start: *id001
- goal:
  - 11.03
  - 4.89
  start: *id001
- goal:
  - 10.93
  - 4.89
  start: *id001
- goal:
  - 0.47
  - 7.5
  start:
  - 6.0
  - 7.0
- goal:
  - 6.5
  - 0.47
  start:
  - 6.0
  - 7.0
- goal:
  - 6.5
  - 11.53
  start:
  - 6.0
  - 8.0
- goal:
  - 11.53
  - 7.9
  start:
  - 6.0
  - 7.0
- goal:
  - 0.47
  - 4.5
  start:
  - 6.0
  - 7.0
- goal:
  - 0.67
  - 7.5
  start:
  - 6.0
  - 7.0
- goal:
  - 6.5
  - 0.67
  start:
  - 6.0
  - 7.0
- goal:
  - 6.5
  - 11.33
  start:
  - 6.0
  - 7.0
